//! Scheduling of the calling thread. The FRI loops (the edge's client, the
//! simulator's stand-in for the controller's real-time OS) must answer within a
//! 1–2 ms period however busy the machine is; camera work must yield to them.
//! Linux keeps policy and nice value per thread, and threads inherit them.

use std::io;

/// SCHED_FIFO priority the FRI loops ask for (1–99; libfranka's control thread
/// asks for the maximum, 80 leaves room above for the kernel's own threads).
pub const FRI_LOOP: i32 = 80;

/// Puts the calling thread in SCHED_FIFO at `priority`. Refused without
/// CAP_SYS_NICE or an rtprio limit: the caller runs on at normal priority.
pub fn real_time(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `param` is a valid sched_param for the duration of the call, and
    // pid 0 names the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Gives the calling thread the lowest normal priority (nice 19).
pub fn background() -> io::Result<()> {
    // SAFETY: setpriority only reads its arguments.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 19) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}
