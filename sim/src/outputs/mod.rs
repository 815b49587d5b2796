//! What watches a run: the run log and camera frames on disk, the camera and the
//! ground truth on Zenoh, and the link relay.

pub mod output;
pub mod publish;
pub mod relay;
