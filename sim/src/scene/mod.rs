//! What the cell holds and how it looks: the scenario file, the true geometry of
//! the sticks, and the depth camera that renders them.

pub mod camera;
pub mod scenario;
pub mod truth;
