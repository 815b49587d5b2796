//! What of the camera crosses the link, sans-IO: the stream of reduced clouds
//! within the byte budget (the voxel coarsens as the link degrades), and the
//! one-off fine snapshot a station perceives on. Full frames never leave the edge.

use common::cloud::{self, DepthFrame, Governor, ReduceParams};
use common::monitor::LinkState;
use common::wire::{self, ReducedCloud};

use super::config::CameraForward;

#[derive(Debug, thiserror::Error)]
#[error("the link's camera settings: {0}")]
pub struct CameraSettingsError(String);

pub struct CameraLink {
    governor: Governor,
    reduce: ReduceParams,
    snapshot: ReduceParams,
}

impl CameraLink {
    pub fn new(c: &CameraForward) -> Result<Self, CameraSettingsError> {
        let error = |e| CameraSettingsError(format!("{e:?}"));
        let reduce =
            ReduceParams::new(c.box_min, c.box_max, c.budget.voxel_max_m).map_err(error)?;
        let snapshot = reduce.with_voxel(c.snapshot_voxel_m).map_err(error)?;
        let governor =
            Governor::new(c.budget).map_err(|e| CameraSettingsError(format!("{e:?}")))?;
        Ok(CameraLink {
            governor,
            reduce,
            snapshot,
        })
    }

    /// The fine cloud of `frame` a station perceives on.
    pub fn snapshot(&self, frame: &DepthFrame) -> ReducedCloud {
        cloud::reduce(frame, &self.snapshot)
    }

    /// The link's quality bounds the stream's budget.
    pub fn set_link(&mut self, now_ns: u64, state: LinkState) {
        let quality = match state {
            LinkState::Up => 1.0,
            LinkState::Degraded => 0.3,
            LinkState::Lost => 0.0,
        };
        self.governor.set_link_quality(now_ns, quality);
    }

    /// Whether the stream may send a frame now.
    pub fn ready(&mut self, now_ns: u64) -> bool {
        self.governor.ready(now_ns)
    }

    /// `frame` reduced at the stream's current voxel and encoded, if the budget
    /// admits it, with the raw bytes it stands for.
    pub fn stream(&mut self, now_ns: u64, frame: &DepthFrame) -> Option<(Vec<u8>, u64)> {
        let params = self.reduce.with_voxel(self.governor.voxel_m()).ok()?;
        let reduced = cloud::reduce(frame, &params);
        let bytes = wire::encode(&reduced);
        self.governor
            .admit(now_ns, bytes.len())
            .then_some((bytes, reduced.source_frame_bytes))
    }
}
