//! Where the operator says a stick is (`--near x,y,z --radius R`, or typed in
//! the live view): a point and a radius, checked before anything uses them.

use nalgebra::Vector3;

/// Smallest and largest radius an operator may give, m: below the first the
/// point is as good as perception; beyond the second the touch search (its
/// travel is at most 15 cm along the palm normal) cannot cover the region.
pub const RADIUS_RANGE_M: (f64, f64) = (0.01, 0.09);

/// The radius of a pointing that gives none, m.
pub const DEFAULT_RADIUS_M: f64 = 0.05;

/// Where the operator says a stick is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Designation {
    /// Base frame, m: a point on the stick, roughly.
    pub point: [f64; 3],
    /// The stick lies within this distance of the point, m; taken as 3σ.
    pub radius_m: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignationError {
    #[error("the designated point {0:?} is not finite")]
    NonFinite([f64; 3]),
    #[error(
        "the designation radius {radius:.3} m is outside {:.2}..{:.2} m",
        RADIUS_RANGE_M.0,
        RADIUS_RANGE_M.1
    )]
    Radius { radius: f64 },
    #[error("the designated point {0:?} is at the robot's base axis: no direction to face it")]
    AtBase([f64; 3]),
    #[error("{0:?} is not x,y,z or x,y,z,radius in metres")]
    Syntax(String),
}

impl Designation {
    pub fn new(point: [f64; 3], radius_m: f64) -> Result<Self, DesignationError> {
        if point.iter().any(|v| !v.is_finite()) {
            return Err(DesignationError::NonFinite(point));
        }
        if !(RADIUS_RANGE_M.0..=RADIUS_RANGE_M.1).contains(&radius_m) {
            return Err(DesignationError::Radius { radius: radius_m });
        }
        if Vector3::new(point[0], point[1], 0.0).norm() < 0.05 {
            return Err(DesignationError::AtBase(point));
        }
        Ok(Designation { point, radius_m })
    }

    /// `x,y,z` or `x,y,z,radius` in metres, as an operator types it; the
    /// radius defaults to [`DEFAULT_RADIUS_M`].
    pub fn parse(text: &str) -> Result<Self, DesignationError> {
        let syntax = || DesignationError::Syntax(text.to_owned());
        let values = text
            .split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| syntax())?;
        match values[..] {
            [x, y, z] => Designation::new([x, y, z], DEFAULT_RADIUS_M),
            [x, y, z, r] => Designation::new([x, y, z], r),
            _ => Err(syntax()),
        }
    }

    pub(crate) fn point(&self) -> Vector3<f64> {
        Vector3::from(self.point)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_operator_types_a_point_and_maybe_a_radius() {
        let d = Designation::parse("0.75, 0.05,0.55").unwrap();
        assert_eq!(
            (d.point, d.radius_m),
            ([0.75, 0.05, 0.55], DEFAULT_RADIUS_M)
        );
        let d = Designation::parse("0.75,-0.1,0.5,0.08").unwrap();
        assert_eq!((d.point, d.radius_m), ([0.75, -0.1, 0.5], 0.08));
        for text in ["", "0.75,0.05", "a,b,c", "1,2,3,4,5", "0.75;0.05;0.55"] {
            assert!(
                matches!(Designation::parse(text), Err(DesignationError::Syntax(_))),
                "{text:?}"
            );
        }
        assert!(matches!(
            Designation::parse("0.75,0.05,0.55,0.5"),
            Err(DesignationError::Radius { .. })
        ));
        assert!(matches!(
            Designation::parse("0,0,0.5"),
            Err(DesignationError::AtBase(_))
        ));
    }
}
