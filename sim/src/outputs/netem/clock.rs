//! The emulator's time, and the one place its threads wait: a [`Clock`] read on
//! demand, and a bell rung whenever something a thread waits for may have
//! changed (a queue moved, the handle flipped a switch, a due time came).
//!
//! A clock that runs with the wall lets a waiter sleep exactly until its due
//! time. A stepped clock (robot time, a `ManualClock`) cannot say when it will
//! get there, so whoever moves it calls [`LinkClock::moved`], which rings the
//! bell once the earliest due time has come; no thread polls it.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use common::clock::{Clock, MonotonicClock};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pacing {
    Wall,
    Stepped,
}

pub struct LinkClock {
    source: Arc<dyn Clock>,
    pacing: Pacing,
    /// How often the bell has rung.
    bell: Mutex<u64>,
    rung: Condvar,
    /// The earliest due time a waiter on a stepped clock registered; `u64::MAX`: none.
    next_due_ns: AtomicU64,
}

impl LinkClock {
    /// Wall time: the process's monotonic clock from now.
    pub fn wall() -> Arc<LinkClock> {
        Self::new(Arc::new(MonotonicClock::new()), Pacing::Wall)
    }

    /// A clock that moves in steps; whoever moves it calls [`LinkClock::moved`].
    pub fn stepped(source: Arc<dyn Clock>) -> Arc<LinkClock> {
        Self::new(source, Pacing::Stepped)
    }

    fn new(source: Arc<dyn Clock>, pacing: Pacing) -> Arc<LinkClock> {
        Arc::new(LinkClock {
            source,
            pacing,
            bell: Mutex::new(0),
            rung: Condvar::new(),
            next_due_ns: AtomicU64::new(u64::MAX),
        })
    }

    pub fn now_ns(&self) -> u64 {
        self.source.now_ns()
    }

    /// The stepped clock moved: wakes the waiters if one of them is due. Costs
    /// an atomic load when none is, so the simulation can call it every cycle.
    pub fn moved(&self) {
        let due = self.next_due_ns.load(Ordering::SeqCst);
        if due != u64::MAX && self.source.now_ns() >= due {
            // Every waiter wakes and registers its due time again.
            self.next_due_ns.store(u64::MAX, Ordering::SeqCst);
            self.ring();
        }
    }

    /// Read before looking at what to wait for, and handed to [`LinkClock::wait`]:
    /// a ring in between makes the wait return at once.
    pub fn generation(&self) -> u64 {
        *self.bell.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn ring(&self) {
        let mut g = self.bell.lock().unwrap_or_else(|p| p.into_inner());
        *g = g.wrapping_add(1);
        self.rung.notify_all();
    }

    /// Blocks until the bell rings after `seen`, the clock reaches `due_ns`, or
    /// `limit` of wall time passes, whichever comes first.
    pub fn wait(&self, seen: u64, due_ns: Option<u64>, limit: Duration) {
        let mut timeout = limit;
        if let Some(due) = due_ns {
            match self.pacing {
                Pacing::Wall => {
                    let left = due.saturating_sub(self.source.now_ns());
                    timeout = timeout.min(Duration::from_nanos(left));
                }
                Pacing::Stepped => {
                    self.next_due_ns.fetch_min(due, Ordering::SeqCst);
                }
            }
            // After registering: a clock that moved past `due` meanwhile is seen here.
            if self.source.now_ns() >= due {
                return;
            }
        }
        let g = self.bell.lock().unwrap_or_else(|p| p.into_inner());
        let _ = self
            .rung
            .wait_timeout_while(g, timeout, |g| *g == seen)
            .unwrap_or_else(|p| p.into_inner());
    }
}

impl Clock for LinkClock {
    fn now_ns(&self) -> u64 {
        self.source.now_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::clock::ManualClock;
    use std::time::Instant;

    #[test]
    fn link_clock_wakes_a_waiter_when_a_stepped_clock_reaches_its_due_time() {
        let manual = ManualClock::at(0);
        let clock = LinkClock::stepped(Arc::new(manual.clone()));
        let waiter = {
            let clock = Arc::clone(&clock);
            std::thread::spawn(move || {
                loop {
                    let seen = clock.generation();
                    if clock.now_ns() >= 5_000_000 {
                        return Instant::now();
                    }
                    clock.wait(seen, Some(5_000_000), Duration::from_secs(10));
                }
            })
        };
        std::thread::sleep(Duration::from_millis(50));
        // Short of the due time: nobody is woken for good.
        manual.advance(Duration::from_millis(4));
        clock.moved();
        std::thread::sleep(Duration::from_millis(50));
        let due_at = Instant::now();
        manual.advance(Duration::from_millis(1));
        clock.moved();
        let woke_at = waiter.join().unwrap();
        assert!(woke_at >= due_at, "woke before the clock was due");
        assert!(
            woke_at - due_at < Duration::from_secs(5),
            "{:?}",
            woke_at - due_at
        );
    }

    #[test]
    fn link_clock_on_the_wall_sleeps_until_the_due_time_and_a_ring_cuts_it_short() {
        let clock = LinkClock::wall();
        let started = Instant::now();
        let due = clock.now_ns() + 30_000_000;
        while clock.now_ns() < due {
            clock.wait(clock.generation(), Some(due), Duration::from_secs(10));
        }
        let waited = started.elapsed();
        assert!(waited < Duration::from_secs(2), "{waited:?}");
        let seen = clock.generation();
        clock.ring();
        let started = Instant::now();
        clock.wait(seen, None, Duration::from_secs(10));
        assert!(started.elapsed() < Duration::from_secs(1));
    }
}
