//! The edge–station link secured with the sample configurations of
//! `config/zenoh/`, over real Zenoh sessions on loopback: the station identity
//! gets its commands, tuning, targets, snapshot and history queries and its
//! heartbeats through; any other peer, authenticated or not, gets no answer and
//! the edge sees nothing.
//!
//! The samples are copied unchanged into a scratch folder, next to the test
//! certificates `make-test-certs.sh` makes there, so their relative paths are
//! exercised too. Endpoints come from `--listen`/`--connect` on free ports.
//!
//! Needs the `zenoh` feature: `cargo test -p common --features zenoh`.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use common::cli::CommonArgs;
use common::link::{Role, peer_config};
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

const ROBOT: &str = "link-test";
/// The keys only the station may query.
const STATION_ONLY: [&str; 5] = [
    "command",
    "params",
    "targets",
    "camera/snapshot",
    "history/events",
];
/// The key only the station may put to.
const HEARTBEAT: &str = "heartbeat";
/// How long any step may take before the test fails.
const TIMEOUT: Duration = Duration::from_secs(20);
/// How long a query waits for answers: the edge answers in milliseconds, and a
/// refused query waits this long for an answer that must not come.
const QUERY: Duration = Duration::from_secs(2);

fn key(suffix: &str) -> String {
    format!("debris/{ROBOT}/{suffix}")
}

/// A folder with copies of every file of `config/zenoh/`, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("link-security-{}-{name}", std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).expect("remove an old scratch folder");
        }
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/zenoh");
        for entry in std::fs::read_dir(&samples).expect("config/zenoh") {
            let path = entry.expect("directory entry").path();
            if path.is_file() {
                std::fs::copy(&path, dir.join(path.file_name().unwrap())).expect("copy a sample");
            }
        }
        Scratch(dir)
    }

    fn file(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    /// Runs the sample script to make the test certificates under `certs/`.
    fn make_certs(&self) {
        let out = Command::new("bash")
            .arg(self.file("make-test-certs.sh"))
            .arg(self.file("certs"))
            .output()
            .expect("run make-test-certs.sh");
        assert!(
            out.status.success(),
            "make-test-certs.sh failed (it needs openssl): {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

fn args(file: Option<&Path>, listen: &[String], connect: &[String]) -> CommonArgs {
    CommonArgs {
        config: None,
        robot_id: ROBOT.to_owned(),
        connect: connect.to_vec(),
        listen: listen.to_vec(),
        zenoh_config: file.map(Path::to_owned),
        verbose: 0,
    }
}

fn open(config: zenoh::Config, who: &str) -> Session {
    zenoh::open(config)
        .wait()
        .unwrap_or_else(|e| panic!("opening the {who} session: {e}"))
}

/// The edge's side: the station-only queryables, answering "ok" and counting,
/// and the heartbeat subscriber, counting.
struct Edge {
    session: Session,
    queries: Arc<AtomicUsize>,
    heartbeats: Arc<AtomicUsize>,
    _queryables: Vec<Queryable<()>>,
    _heartbeat: Subscriber<()>,
}

impl Edge {
    fn open(config: zenoh::Config) -> Edge {
        let session = open(config, "edge");
        let queries = Arc::new(AtomicUsize::new(0));
        let queryables = STATION_ONLY
            .iter()
            .map(|suffix| {
                let queries = queries.clone();
                session
                    .declare_queryable(key(suffix))
                    .callback(move |query| {
                        queries.fetch_add(1, Ordering::SeqCst);
                        query
                            .reply(query.key_expr().clone(), "ok")
                            .wait()
                            .expect("reply");
                    })
                    .wait()
                    .expect("declare a queryable")
            })
            .collect();
        let heartbeats = Arc::new(AtomicUsize::new(0));
        let heard = heartbeats.clone();
        let heartbeat = session
            .declare_subscriber(key(HEARTBEAT))
            .callback(move |_| {
                heard.fetch_add(1, Ordering::SeqCst);
            })
            .wait()
            .expect("declare the heartbeat subscriber");
        Edge {
            session,
            queries,
            heartbeats,
            _queryables: queryables,
            _heartbeat: heartbeat,
        }
    }

    fn queries(&self) -> usize {
        self.queries.load(Ordering::SeqCst)
    }

    fn heartbeats(&self) -> usize {
        self.heartbeats.load(Ordering::SeqCst)
    }
}

/// Waits until `done` holds, failing after [`TIMEOUT`].
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + TIMEOUT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn connected(session: &Session, to: &Session) -> bool {
    let zid = to.zid();
    session.info().peers_zid().wait().any(|z| z == zid)
}

/// The payloads of the successful replies to one query on `key`.
fn answers(session: &Session, key: &str, timeout: Duration) -> Vec<String> {
    let replies = session
        .get(key)
        .timeout(timeout)
        .wait()
        .expect("send a query");
    let deadline = Instant::now() + timeout + TIMEOUT;
    let mut answers = Vec::new();
    // The channel closes when the query completes: answered, or timed out.
    while let Ok(Some(reply)) = replies.recv_deadline(deadline) {
        if let Ok(sample) = reply.result() {
            answers.push(
                sample
                    .payload()
                    .try_to_string()
                    .expect("UTF-8")
                    .into_owned(),
            );
        }
    }
    answers
}

fn put_heartbeat(session: &Session) {
    session.put(key(HEARTBEAT), "beat").wait().expect("put");
}

/// The station gets "ok" on every station-only key and the edge hears its
/// heartbeat. It retries until the edge's declarations have reached it, which
/// follows the connection shortly.
fn station_is_answered(edge: &Edge, station: &Session) {
    for suffix in STATION_ONLY {
        let before = edge.queries();
        wait_for(
            &format!("the edge to answer the station on {suffix}"),
            || answers(station, &key(suffix), QUERY) == ["ok"],
        );
        assert!(
            edge.queries() > before,
            "the edge did not see the {suffix} query"
        );
    }
    let before = edge.heartbeats();
    wait_for("the edge to hear the station's heartbeat", || {
        put_heartbeat(station);
        edge.heartbeats() > before
    });
}

/// `peer`, connected to the edge but not the station, gets no answer and the
/// edge sees none of its queries or heartbeats.
fn others_are_refused(edge: &Edge, peer: &Session) {
    wait_for("the peer to connect to the edge", || {
        connected(peer, &edge.session)
    });
    let before = edge.queries();
    let heartbeats = edge.heartbeats();
    // Put first: the refused queries below give it time to arrive.
    put_heartbeat(peer);
    for suffix in STATION_ONLY {
        assert_eq!(
            answers(peer, &key(suffix), QUERY),
            Vec::<String>::new(),
            "a peer other than the station was answered on {suffix}"
        );
    }
    assert_eq!(
        edge.queries(),
        before,
        "the edge saw queries from a peer other than the station"
    );
    assert_eq!(
        edge.heartbeats(),
        heartbeats,
        "the edge heard a heartbeat from a peer other than the station"
    );
}

/// `site` publishes a depth frame and the edge receives it.
fn robot_site_reaches_the_edge(edge: &Edge, site: &Session) {
    let frames = edge
        .session
        .declare_subscriber(key("camera/depth"))
        .wait()
        .expect("subscribe to depth frames");
    let deadline = Instant::now() + TIMEOUT;
    loop {
        site.put(key("camera/depth"), "frame").wait().expect("put");
        if let Some(sample) = frames
            .recv_timeout(Duration::from_millis(100))
            .expect("subscriber open")
        {
            assert_eq!(sample.payload().try_to_string().unwrap(), "frame");
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the edge never received the robot site's depth frame"
        );
    }
}

#[test]
fn over_mutual_tls_only_the_station_certificate_commands_the_edge() {
    let dir = Scratch::new("tls");
    dir.make_certs();
    let tls = format!("tls/127.0.0.1:{}", free_port());
    let tcp = format!("tcp/127.0.0.1:{}", free_port());
    let edge_args = args(
        Some(&dir.file("edge-tls.json5")),
        &[tls.clone(), tcp.clone()],
        &[],
    );
    let edge = Edge::open(peer_config(&edge_args, Role::Hub).expect("edge config"));

    let station_args = args(Some(&dir.file("station-tls.json5")), &[], &[tls.clone()]);
    let station = open(
        peer_config(&station_args, Role::Spoke).expect("station config"),
        "station",
    );
    station_is_answered(&edge, &station);

    // A certificate from the same CA, so the handshake succeeds: only the
    // access control tells it from the station.
    let mut intruder_config = peer_config(&station_args, Role::Spoke).expect("intruder config");
    for (setting, file) in [
        ("connect_certificate", "intruder.pem"),
        ("connect_private_key", "intruder-key.pem"),
    ] {
        let path = dir.file("certs").join(file);
        intruder_config
            .insert_json5(
                &format!("transport/link/tls/{setting}"),
                &serde_json::Value::from(path.to_str().unwrap()).to_string(),
            )
            .expect("intruder certificate");
    }
    let intruder = open(intruder_config, "intruder");
    others_are_refused(&edge, &intruder);

    // The simulator needs no configuration: plain TCP on loopback.
    let site_args = args(None, &[], &[tcp]);
    let site = open(
        peer_config(&site_args, Role::Spoke).expect("site config"),
        "sim",
    );
    robot_site_reaches_the_edge(&edge, &site);
    others_are_refused(&edge, &site);
}

#[test]
fn with_user_and_password_only_the_station_login_commands_the_edge() {
    let dir = Scratch::new("usrpwd");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let edge_args = args(
        Some(&dir.file("edge-usrpwd.json5")),
        &[endpoint.clone()],
        &[],
    );
    let edge = Edge::open(peer_config(&edge_args, Role::Hub).expect("edge config"));

    let station_args = args(
        Some(&dir.file("station-usrpwd.json5")),
        &[],
        &[endpoint.clone()],
    );
    let station_config = peer_config(&station_args, Role::Spoke).expect("station config");
    let station = open(station_config.clone(), "station");
    station_is_answered(&edge, &station);

    // A valid login that is not the station's: the camera driver's.
    let site_args = args(Some(&dir.file("sim-usrpwd.json5")), &[], &[endpoint]);
    let site = open(
        peer_config(&site_args, Role::Spoke).expect("sim config"),
        "sim",
    );
    robot_site_reaches_the_edge(&edge, &site);
    others_are_refused(&edge, &site);

    // The station's name with a wrong password: the edge refuses the login.
    let mut guesser_config = station_config;
    guesser_config
        .insert_json5("transport/auth/usrpwd/password", r#""guess""#)
        .expect("password");
    let guesser = open(guesser_config, "password guesser");
    let watch = Instant::now() + QUERY;
    while Instant::now() < watch {
        assert!(
            !connected(&guesser, &edge.session),
            "the edge accepted a wrong password"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = edge.queries();
    let heartbeats = edge.heartbeats();
    put_heartbeat(&guesser);
    for suffix in STATION_ONLY {
        assert_eq!(
            answers(&guesser, &key(suffix), QUERY),
            Vec::<String>::new(),
            "a wrong password was answered on {suffix}"
        );
    }
    assert_eq!(
        edge.queries(),
        before,
        "the edge saw a query with a wrong password"
    );
    assert_eq!(
        edge.heartbeats(),
        heartbeats,
        "the edge heard a heartbeat with a wrong password"
    );
}
