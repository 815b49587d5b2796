//! What watches a run: the run log and camera frames on disk, the camera and the
//! ground truth on Zenoh, and the link relay, which is the userspace link
//! emulator (`netem`) on robot time.

pub mod netem;
pub mod output;
pub mod publish;
pub mod relay;
