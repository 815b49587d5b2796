//! `edge doctor`: whether this host can run the FRI loop at the controller's
//! send period, as one table of checks (pass, warn or fail, what was measured,
//! the fix). The facts are read from the live host ([`HostFacts::read`]); the
//! judgement of them ([`judge`]) is a pure function, tested on made-up hosts.

use std::net::{IpAddr, Ipv4Addr};
use std::path::Path;
use std::time::Duration;

use common::priority::{self, RtRequest};
use serde::Serialize;

use crate::core::config::fri::FriConfig;
use crate::runtime::loopback::{self, TimingError, TimingReport};

#[derive(Debug, Clone, clap::Args)]
pub struct DoctorArgs {
    /// Print the checks as JSON.
    #[arg(long)]
    pub json: bool,
    /// Length of the loopback timing run, s.
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    pub seconds: f64,
    /// The send period the controller will use, ms: 1, 2, 5 or 10
    /// [default: the configuration's fri.send_period_ms].
    #[arg(long, value_name = "MS", value_parser = send_period)]
    pub period_ms: Option<u64>,
    /// The controller's KONI address: the network check follows the route to
    /// it [default: the configuration's fri.controller].
    #[arg(long, value_name = "IP")]
    pub controller: Option<Ipv4Addr>,
    /// The CPU `edge run --cpu` will pin the FRI loop to.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// The SCHED_FIFO priority `edge run --rt-priority` will ask for.
    #[arg(long, value_name = "N", default_value_t = priority::FRI_LOOP)]
    pub rt_priority: i32,
}

fn send_period(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(ms @ (1 | 2 | 5 | 10)) => Ok(ms),
        _ => Err("FRI's send periods are 1, 2, 5 and 10 ms".to_owned()),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Pass,
    Warn,
    Fail,
}

impl Verdict {
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Warn => "warn",
            Verdict::Fail => "fail",
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub check: &'static str,
    pub verdict: Verdict,
    /// What was found, in the host's own terms.
    pub measured: String,
    /// What to do about a warning or a failure; empty on a pass.
    pub fix: String,
}

/// Everything the checks judge, as read from the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostFacts {
    /// `uname -r` and `uname -v`.
    pub kernel_release: String,
    pub kernel_version: String,
    /// `/sys/kernel/realtime`, which PREEMPT_RT kernels have.
    pub realtime_flag: bool,
    /// SCHED_FIFO at the requested priority, tried on a thread: the refusal.
    pub fifo_refused: Option<String>,
    pub rtprio_limit: Option<u64>,
    pub cap_sys_nice: bool,
    /// The priority the probe asked for.
    pub rt_priority: i32,
    /// RLIMIT_MEMLOCK, bytes; `None`: unlimited.
    pub memlock_limit: Option<u64>,
    pub cap_ipc_lock: bool,
    /// The frequency governor of each CPU that exposes one.
    pub governors: Vec<String>,
    pub cpus: usize,
    /// `/sys/devices/system/cpu/isolated` and `nohz_full`, as the kernel lists them.
    pub isolated: String,
    pub nohz_full: String,
    pub controller: Ipv4Addr,
    /// The route the kernel takes to the controller.
    pub route: Option<Route>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub interface: String,
    /// `None`: the controller is on the interface's own subnet.
    pub gateway: Option<Ipv4Addr>,
    /// Mbit/s; `None` where the driver does not say (virtual interfaces).
    pub speed_mbit: Option<u64>,
    pub operstate: String,
    pub mtu: Option<u32>,
}

fn read_trimmed(path: impl AsRef<Path>) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_owned())
}

impl HostFacts {
    /// Reads the live host; tries SCHED_FIFO at `rt_priority` on a thread of its own.
    pub fn read(controller: Ipv4Addr, rt_priority: i32) -> Self {
        let cpu_dir = Path::new("/sys/devices/system/cpu");
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let mut governors = Vec::new();
        for cpu in 0..cpus {
            if let Some(g) =
                read_trimmed(cpu_dir.join(format!("cpu{cpu}/cpufreq/scaling_governor")))
            {
                governors.push(g);
            }
        }
        let fifo_refused = std::thread::spawn(move || {
            priority::real_time(rt_priority)
                .err()
                .map(|e| e.to_string())
        })
        .join()
        .unwrap_or_else(|_| Some("the probe thread panicked".to_owned()));
        HostFacts {
            kernel_release: read_trimmed("/proc/sys/kernel/osrelease").unwrap_or_default(),
            kernel_version: read_trimmed("/proc/sys/kernel/version").unwrap_or_default(),
            realtime_flag: read_trimmed("/sys/kernel/realtime").is_some_and(|v| v == "1"),
            fifo_refused,
            rtprio_limit: priority::rtprio_limit().ok(),
            cap_sys_nice: priority::capable(priority::CAP_SYS_NICE).unwrap_or(false),
            rt_priority,
            memlock_limit: priority::memlock_limit().unwrap_or(Some(0)),
            cap_ipc_lock: priority::capable(priority::CAP_IPC_LOCK).unwrap_or(false),
            governors,
            cpus,
            isolated: read_trimmed(cpu_dir.join("isolated")).unwrap_or_default(),
            nohz_full: read_trimmed(cpu_dir.join("nohz_full")).unwrap_or_default(),
            controller,
            route: std::fs::read_to_string("/proc/net/route")
                .ok()
                .and_then(|table| route_to(&table, controller))
                .map(|(interface, gateway)| {
                    let net = Path::new("/sys/class/net").join(&interface);
                    Route {
                        speed_mbit: read_trimmed(net.join("speed"))
                            .and_then(|s| s.parse::<i64>().ok())
                            .and_then(|s| u64::try_from(s).ok()),
                        operstate: read_trimmed(net.join("operstate")).unwrap_or_default(),
                        mtu: read_trimmed(net.join("mtu")).and_then(|s| s.parse().ok()),
                        interface,
                        gateway,
                    }
                }),
        }
    }
}

/// The interface and gateway of the most specific route to `to` in a
/// `/proc/net/route` table (addresses as the kernel prints them: hex, in the
/// host's byte order).
pub fn route_to(table: &str, to: Ipv4Addr) -> Option<(String, Option<Ipv4Addr>)> {
    let address = |hex: &str| {
        u32::from_str_radix(hex, 16)
            .ok()
            .map(|v| Ipv4Addr::from(v.to_ne_bytes()))
    };
    let target = u32::from(to);
    table
        .lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (iface, dest, gateway, flags, mask) =
                (f.first()?, f.get(1)?, f.get(2)?, f.get(3)?, f.get(7)?);
            let up = u32::from_str_radix(flags, 16).ok()? & 1 == 1;
            let (dest, gateway, mask) = (
                u32::from(address(dest)?),
                address(gateway)?,
                u32::from(address(mask)?),
            );
            (up && target & mask == dest & mask).then(|| {
                let via = (!gateway.is_unspecified()).then_some(gateway);
                (mask.count_ones(), (iface.to_string(), via))
            })
        })
        .max_by_key(|(bits, _)| *bits)
        .map(|(_, route)| route)
}

fn check(check: &'static str, verdict: Verdict, measured: String, fix: &str) -> Check {
    Check {
        check,
        verdict,
        measured,
        fix: if verdict == Verdict::Pass {
            String::new()
        } else {
            fix.to_owned()
        },
    }
}

/// The table for `facts` and a timing run (or why it could not run), with the
/// CPU the FRI loop will be pinned to.
pub fn judge(
    facts: &HostFacts,
    timing: &Result<TimingReport, String>,
    cpu: Option<usize>,
) -> Vec<Check> {
    let mut rows = Vec::new();

    let rt_kernel = facts.realtime_flag || facts.kernel_version.contains("PREEMPT_RT");
    rows.push(check(
        "real-time kernel",
        if rt_kernel {
            Verdict::Pass
        } else {
            Verdict::Warn
        },
        format!(
            "{} ({})",
            facts.kernel_release,
            preemption(&facts.kernel_version)
        ),
        "boot a PREEMPT_RT kernel (Debian: linux-image-rt-amd64; Ubuntu: the real-time \
         kernel of Ubuntu Pro); a stock kernel misses 1 ms deadlines under load",
    ));

    rows.push(check(
        "SCHED_FIFO",
        if facts.fifo_refused.is_none() {
            Verdict::Pass
        } else {
            Verdict::Fail
        },
        {
            let allowed = match (facts.cap_sys_nice, facts.rtprio_limit) {
                (true, _) => "CAP_SYS_NICE held".to_owned(),
                (false, Some(l)) => format!("rtprio limit {l}"),
                (false, None) => "rtprio limit unknown".to_owned(),
            };
            match &facts.fifo_refused {
                None => format!("priority {} granted ({allowed})", facts.rt_priority),
                Some(e) => format!("priority {} refused: {e} ({allowed})", facts.rt_priority),
            }
        },
        "LimitRTPRIO=80 in the edge's unit (config/systemd/edge.service), or \
         '<user> - rtprio 80' in /etc/security/limits.d/ and log in again",
    ));

    let lockable = facts.memlock_limit.is_none() || facts.cap_ipc_lock;
    rows.push(check(
        "memory locking",
        if lockable {
            Verdict::Pass
        } else {
            Verdict::Warn
        },
        match (facts.memlock_limit, facts.cap_ipc_lock) {
            (None, _) => "RLIMIT_MEMLOCK unlimited".to_owned(),
            (Some(_), true) => "CAP_IPC_LOCK held".to_owned(),
            (Some(b), false) => format!("RLIMIT_MEMLOCK {} KiB, no CAP_IPC_LOCK", b / 1024),
        },
        "LimitMEMLOCK=infinity in the edge's unit, or '<user> - memlock unlimited' in \
         /etc/security/limits.d/",
    ));

    let performance = facts
        .governors
        .iter()
        .filter(|g| *g == "performance")
        .count();
    rows.push(check(
        "CPU frequency governor",
        if !facts.governors.is_empty() && performance == facts.governors.len() {
            Verdict::Pass
        } else {
            Verdict::Warn
        },
        if facts.governors.is_empty() {
            "not exposed (a virtual machine, or the firmware decides)".to_owned()
        } else {
            let mut kinds: Vec<&String> = facts.governors.iter().collect();
            kinds.sort();
            kinds.dedup();
            kinds
                .iter()
                .map(|k| {
                    format!(
                        "{k} on {} CPU(s)",
                        facts.governors.iter().filter(|g| g == k).count()
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        },
        "cpupower frequency-set -g performance (and C-states limited in the firmware \
         setup): a CPU waking from a deep sleep state costs a cycle",
    ));

    let isolated = !facts.isolated.is_empty();
    let pinned_in = cpu.is_some_and(|c| cpu_list_contains(&facts.isolated, c));
    rows.push(check(
        "isolated CPUs",
        match (isolated, cpu) {
            (true, None) => Verdict::Pass,
            (true, Some(_)) if pinned_in => Verdict::Pass,
            _ => Verdict::Warn,
        },
        match (isolated, cpu) {
            (false, _) => format!("none of {} CPU(s)", facts.cpus),
            (true, Some(c)) if !pinned_in => {
                format!(
                    "{} (nohz_full {}), but --cpu {c} is not among them",
                    facts.isolated,
                    or_none(&facts.nohz_full)
                )
            }
            (true, _) => format!(
                "{} (nohz_full {})",
                facts.isolated,
                or_none(&facts.nohz_full)
            ),
        },
        "isolcpus=N nohz_full=N rcu_nocbs=N on the kernel command line, then \
         `edge run --cpu N`: nothing else is scheduled there",
    ));

    rows.push(match &facts.route {
        _ if facts.controller.is_loopback() => check(
            "NIC to the controller",
            Verdict::Warn,
            format!(
                "{} is this host (a simulator): no NIC to check",
                facts.controller
            ),
            "check the robot's configuration (`edge --config config/edge-iiwa.toml doctor`) \
             or give --controller",
        ),
        None => check(
            "NIC to the controller",
            Verdict::Fail,
            format!("no route to {}", facts.controller),
            "give the edge's KONI port an address on the controller's subnet (for example \
             172.31.1.148/24 for 172.31.1.147) and cable it straight to KONI",
        ),
        Some(r) => {
            let speed = r
                .speed_mbit
                .map_or("speed unknown".to_owned(), |s| format!("{s} Mbit/s"));
            let mtu = r.mtu.map_or(String::new(), |m| format!(", MTU {m}"));
            let measured = match r.gateway {
                Some(g) => format!(
                    "{} via gateway {g} on {} ({speed}, {}{mtu})",
                    facts.controller, r.interface, r.operstate
                ),
                None => format!(
                    "{} on {} ({speed}, {}{mtu})",
                    facts.controller, r.interface, r.operstate
                ),
            };
            let verdict = if r.gateway.is_some()
                || r.operstate != "up"
                || r.speed_mbit.is_some_and(|s| s < 100)
            {
                Verdict::Warn
            } else {
                Verdict::Pass
            };
            check(
                "NIC to the controller",
                verdict,
                measured,
                "a direct, dedicated link to KONI: no gateway or switch shared with other \
                 traffic, 100 Mbit/s or faster, link up",
            )
        }
    });

    rows.push(match timing {
        Err(e) => check(
            "FRI loop timing",
            Verdict::Fail,
            format!("could not run: {e}"),
            "see the error: the loopback timing run needs two UDP sockets on 127.0.0.1",
        ),
        Ok(t) => {
            let verdict = if t.received < t.sent || t.wake_p99_us > 0.5 * t.period_us {
                Verdict::Fail
            } else if t.wake_p99_us > 0.1 * t.period_us
                || t.wake_max_us > 0.5 * t.period_us
                || t.late_answers > 0
            {
                Verdict::Warn
            } else {
                Verdict::Pass
            };
            check(
                "FRI loop timing",
                verdict,
                format!(
                    "wake-up p50 {:.0} / p99 {:.0} / max {:.0} us against a {:.0} us period; \
                     {} of {} answers late",
                    t.wake_p50_us,
                    t.wake_p99_us,
                    t.wake_max_us,
                    t.period_us,
                    t.late_answers,
                    t.sent
                ),
                &format!(
                    "the checks above (real-time kernel, SCHED_FIFO, isolated CPU, performance \
                     governor){}",
                    if t.period_us < 2000.0 {
                        "; or a 2 ms send period (the Sunrise application's and \
                         fri.send_period_ms)"
                    } else {
                        ""
                    }
                ),
            )
        }
    });
    rows
}

fn or_none(list: &str) -> &str {
    if list.is_empty() { "none" } else { list }
}

/// How the kernel preempts, from `uname -v`.
fn preemption(version: &str) -> &'static str {
    if version.contains("PREEMPT_RT") {
        "PREEMPT_RT"
    } else if version.contains("PREEMPT_DYNAMIC") {
        "PREEMPT_DYNAMIC, not real-time"
    } else if version.contains("PREEMPT") {
        "PREEMPT, not real-time"
    } else {
        "no preemption"
    }
}

/// Whether a kernel CPU list ("2-3,6") holds `cpu`.
pub fn cpu_list_contains(list: &str, cpu: usize) -> bool {
    list.split(',').filter(|p| !p.is_empty()).any(|part| {
        let mut ends = part.trim().splitn(2, '-').map(|n| n.parse::<usize>().ok());
        match (ends.next().flatten(), ends.next()) {
            (Some(a), None) => a == cpu,
            (Some(a), Some(Some(b))) => (a..=b).contains(&cpu),
            _ => false,
        }
    })
}

/// What `edge doctor` prints and exits with.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub checks: Vec<Check>,
    /// The timing run's figures, when it ran.
    pub timing: Option<TimingReport>,
}

impl Report {
    pub fn failed(&self) -> bool {
        self.checks.iter().any(|c| c.verdict == Verdict::Fail)
    }

    /// The table, one check a line, the fix under a check that needs one.
    pub fn table(&self) -> String {
        let width = self.checks.iter().map(|c| c.check.len()).max().unwrap_or(0);
        let mut out = String::new();
        for c in &self.checks {
            out.push_str(&format!(
                "{:<width$}  {:<4}  {}\n",
                c.check,
                c.verdict.word(),
                c.measured
            ));
            if !c.fix.is_empty() {
                out.push_str(&format!("{:<width$}        fix: {}\n", "", c.fix));
            }
        }
        out
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DoctorError {
    #[error(
        "fri.controller is \"any\" (or not IPv4) in the configuration: give the controller's \
         KONI address with --controller"
    )]
    NoController,
}

/// Reads the host, runs the timing, judges. The controller's address and send
/// period are `args`' or else `fri`'s. Progress goes to `progress`.
pub fn run(
    args: &DoctorArgs,
    fri: &FriConfig,
    progress: impl Fn(&str),
) -> Result<Report, DoctorError> {
    let controller = match (args.controller, fri.controller.ip()) {
        (Some(ip), _) | (None, Some(IpAddr::V4(ip))) => ip,
        _ => return Err(DoctorError::NoController),
    };
    let period_ms = args.period_ms.unwrap_or(u64::from(fri.send_period_ms));
    let facts = HostFacts::read(controller, args.rt_priority);
    progress(&format!(
        "edge doctor: timing the FRI loop at {period_ms} ms for {:.0} s",
        args.seconds
    ));
    let request = RtRequest {
        priority: args.rt_priority,
        cpu: args.cpu,
        lock_memory: true,
    };
    let timing = loopback::run(
        Duration::from_millis(period_ms),
        Duration::from_secs_f64(args.seconds.clamp(0.1, 600.0)),
        request,
    )
    .map_err(|e: TimingError| e.to_string());
    Ok(Report {
        checks: judge(&facts, &timing, args.cpu),
        timing: timing.ok(),
    })
}

#[cfg(test)]
mod tests {
    use common::priority::RtGranted;

    use super::*;

    const ROUTES: &str = "\
Iface\tDestination\tGateway \tFlags\tRefCnt\tUse\tMetric\tMask\t\tMTU\tWindow\tIRTT
eth0\t00000000\t010200C0\t0003\t0\t0\t0\t00000000\t0\t0\t0
eth0\t000200C0\t00000000\t0001\t0\t0\t0\t00FFFFFF\t0\t0\t0
enp3s0\t00011FAC\t00000000\t0001\t0\t0\t0\t00FFFFFF\t0\t0\t0
";

    fn good_host() -> HostFacts {
        HostFacts {
            kernel_release: "6.12.0-rt-amd64".into(),
            kernel_version: "#1 SMP PREEMPT_RT Debian".into(),
            realtime_flag: true,
            fifo_refused: None,
            rtprio_limit: Some(95),
            cap_sys_nice: false,
            rt_priority: 80,
            memlock_limit: None,
            cap_ipc_lock: false,
            governors: vec!["performance".into(); 4],
            cpus: 4,
            isolated: "2-3".into(),
            nohz_full: "2-3".into(),
            controller: Ipv4Addr::new(172, 31, 1, 147),
            route: Some(Route {
                interface: "enp3s0".into(),
                gateway: None,
                speed_mbit: Some(1000),
                operstate: "up".into(),
                mtu: Some(1500),
            }),
        }
    }

    fn timing(p99_us: f64, late: u64) -> Result<TimingReport, String> {
        Ok(TimingReport {
            period_us: 1000.0,
            sent: 10_000,
            received: 10_000,
            wake_p50_us: 20.0,
            wake_p99_us: p99_us,
            wake_max_us: p99_us * 2.0,
            late_answers: late,
            rt: RtGranted::default(),
        })
    }

    fn verdicts(rows: &[Check]) -> Vec<(&'static str, Verdict)> {
        rows.iter().map(|c| (c.check, c.verdict)).collect()
    }

    #[test]
    fn the_most_specific_route_names_the_interface_and_any_gateway() {
        assert_eq!(
            route_to(ROUTES, Ipv4Addr::new(172, 31, 1, 147)),
            Some(("enp3s0".into(), None))
        );
        assert_eq!(
            route_to(ROUTES, Ipv4Addr::new(10, 0, 0, 1)),
            Some(("eth0".into(), Some(Ipv4Addr::new(192, 0, 2, 1))))
        );
        assert_eq!(
            route_to("Iface\tDestination\n", Ipv4Addr::new(10, 0, 0, 1)),
            None
        );
    }

    #[test]
    fn a_prepared_host_passes_every_check() {
        let rows = judge(&good_host(), &timing(60.0, 0), Some(3));
        assert!(rows.iter().all(|c| c.verdict == Verdict::Pass), "{rows:#?}");
        assert!(
            rows.iter()
                .all(|c| c.fix.is_empty() && !c.measured.is_empty())
        );
        assert_eq!(rows.len(), 7);
    }

    #[test]
    fn a_stock_desktop_warns_and_a_refused_priority_fails() {
        let host = HostFacts {
            kernel_version: "#1 SMP PREEMPT_DYNAMIC".into(),
            realtime_flag: false,
            fifo_refused: Some("Operation not permitted (os error 1)".into()),
            rtprio_limit: Some(0),
            memlock_limit: Some(8 << 20),
            governors: vec!["powersave".into(), "performance".into()],
            isolated: String::new(),
            route: Some(Route {
                gateway: Some(Ipv4Addr::new(192, 168, 0, 1)),
                ..good_host().route.unwrap()
            }),
            ..good_host()
        };
        let rows = judge(&host, &timing(400.0, 3), None);
        assert_eq!(
            verdicts(&rows),
            [
                ("real-time kernel", Verdict::Warn),
                ("SCHED_FIFO", Verdict::Fail),
                ("memory locking", Verdict::Warn),
                ("CPU frequency governor", Verdict::Warn),
                ("isolated CPUs", Verdict::Warn),
                ("NIC to the controller", Verdict::Warn),
                ("FRI loop timing", Verdict::Warn),
            ]
        );
        assert!(
            rows.iter()
                .filter(|c| c.verdict != Verdict::Pass)
                .all(|c| !c.fix.is_empty())
        );
        assert!(
            rows[2].measured.contains("8192 KiB"),
            "{}",
            rows[2].measured
        );
        assert!(
            rows[3]
                .measured
                .contains("performance on 1 CPU(s), powersave on 1 CPU(s)")
        );
    }

    #[test]
    fn timing_that_misses_half_the_period_or_an_answer_fails() {
        let slow = judge(&good_host(), &timing(600.0, 0), None);
        assert_eq!(slow[6].verdict, Verdict::Fail);
        let mut lost = timing(60.0, 0).unwrap();
        lost.received -= 1;
        assert_eq!(
            judge(&good_host(), &Ok(lost), None)[6].verdict,
            Verdict::Fail
        );
        assert_eq!(
            judge(&good_host(), &Err("no sockets".into()), None)[6].verdict,
            Verdict::Fail
        );
    }

    #[test]
    fn a_pinned_cpu_outside_the_isolated_ones_warns() {
        let rows = judge(&good_host(), &timing(60.0, 0), Some(1));
        assert_eq!(rows[4].verdict, Verdict::Warn);
        assert!(rows[4].measured.contains("--cpu 1"));
    }

    #[test]
    fn a_simulator_on_this_host_has_no_nic_to_check() {
        let host = HostFacts {
            controller: Ipv4Addr::LOCALHOST,
            route: None,
            ..good_host()
        };
        let rows = judge(&host, &timing(60.0, 0), Some(3));
        assert_eq!(rows[5].verdict, Verdict::Warn);
        assert!(
            rows[5].measured.contains("this host"),
            "{}",
            rows[5].measured
        );
    }

    #[test]
    fn cpu_lists_read_as_the_kernel_writes_them() {
        assert!(cpu_list_contains("2-3,6", 3));
        assert!(cpu_list_contains("2-3,6", 6));
        assert!(!cpu_list_contains("2-3,6", 4));
        assert!(!cpu_list_contains("", 0));
    }
}
