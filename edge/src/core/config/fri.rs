//! `[fri]` of the edge's configuration: how the edge meets the robot controller:
//! the port it listens on, the one address it answers, the period the robot
//! application was set up for, the IO the hand is on and the connection quality
//! torques are commanded at.

// The address type alone, from core: the edge core opens no sockets.
use core::net::IpAddr;

use serde::Deserialize;

use common::config::{Validate, Validator};
use common::fri::ConnectionQuality;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FriConfig {
    /// UDP port the FRI client binds (`edge run --fri-port` overrides it).
    pub port: u16,
    /// The controller's address (on KONI, for a real robot): datagrams from
    /// any other sender are counted and dropped, unanswered. "any" answers
    /// whoever sends.
    pub controller: ControllerAddress,
    /// The send period the robot application configures, ms: the period the
    /// host was checked at (`edge doctor`); monitoring messages that say
    /// another are counted.
    pub send_period_ms: u32,
    pub hand: HandIo,
    pub quality: QualityThresholds,
}

/// Who may talk FRI to the edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(try_from = "String")]
pub enum ControllerAddress {
    Any,
    Only(IpAddr),
}

impl ControllerAddress {
    pub fn accepts(&self, sender: IpAddr) -> bool {
        match self {
            ControllerAddress::Any => true,
            ControllerAddress::Only(ip) => *ip == sender,
        }
    }

    /// The address to check the route to; `None` for "any".
    pub fn ip(&self) -> Option<IpAddr> {
        match self {
            ControllerAddress::Any => None,
            ControllerAddress::Only(ip) => Some(*ip),
        }
    }
}

impl TryFrom<String> for ControllerAddress {
    type Error = String;

    fn try_from(text: String) -> Result<Self, String> {
        if text == "any" {
            return Ok(ControllerAddress::Any);
        }
        text.parse()
            .map(ControllerAddress::Only)
            .map_err(|_| format!("`{text}` is neither an IP address nor \"any\""))
    }
}

/// The Sunrise IO signals the hand is on, as the controller names them in FRI
/// (a signal of an IO group is `Group.Signal`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandIo {
    /// Analog output the closure is commanded on, 0 open .. 1 closed.
    pub command: String,
    /// Analog input carrying the measured closure.
    pub state: String,
}

/// FRI's connection quality torques are commanded at: below `command_at` the
/// edge sends zero torque and the task holds; it commands again once the
/// quality is back at `start_at`, so a connection that flickers at the
/// threshold does not flicker the torque.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QualityThresholds {
    pub command_at: QualityLevel,
    pub start_at: QualityLevel,
}

/// The qualities FRI commands at (below GOOD the controller itself refuses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QualityLevel {
    Good,
    Excellent,
}

impl QualityLevel {
    pub fn admits(self, quality: ConnectionQuality) -> bool {
        let least = match self {
            QualityLevel::Good => ConnectionQuality::Good,
            QualityLevel::Excellent => ConnectionQuality::Excellent,
        };
        quality as i32 >= least as i32
    }
}

/// Longest name a FRI IO value carries.
const MAX_IO_NAME: usize = 64;

impl Validate for FriConfig {
    fn validate(&self, v: &mut Validator) {
        if !matches!(self.send_period_ms, 1 | 2 | 5 | 10) {
            v.error(
                "send_period_ms",
                format!(
                    "{} ms is none of FRI's 1, 2, 5 and 10 ms (1 or 2 for torque control)",
                    self.send_period_ms
                ),
            );
        }
        for (field, name) in [
            ("hand.command", &self.hand.command),
            ("hand.state", &self.hand.state),
        ] {
            if name.is_empty() || name.len() > MAX_IO_NAME {
                v.error(
                    field,
                    format!("an IO name of 1 to {MAX_IO_NAME} characters, not {name:?}"),
                );
            }
        }
        if self.quality.start_at < self.quality.command_at {
            v.error(
                "quality.start_at",
                "must be at least quality.command_at: commanding would start below where it stops",
            );
        }
    }
}
