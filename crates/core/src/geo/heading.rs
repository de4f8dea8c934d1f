//! The vehicle heading of a query, in either of the two conventions users send (SPEC §2).

/// The vehicle heading of a query: exactly one of the two conventions (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heading {
    /// ENU yaw in radians, 0 = east, counter-clockwise positive (REP-103).
    Yaw(f64),
    /// Compass heading in degrees, 0 = north, clockwise.
    CompassDeg(f64),
}

/// Why a query's heading fields do not give one heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HeadingError {
    /// Neither field was given.
    #[error(
        "a query needs its heading: `yaw` (radians, ENU) or `compass_deg` (degrees from north, clockwise)"
    )]
    Missing,
    /// Both fields were given.
    #[error("give exactly one of `yaw` and `compass_deg`, not both")]
    Ambiguous,
    /// The value is NaN or infinite.
    #[error("the heading must be a finite number")]
    NotFinite,
}

impl HeadingError {
    /// The stable error code of the API (`missing_heading`, `ambiguous_heading`, `bad_heading`).
    pub fn code(&self) -> &'static str {
        match self {
            HeadingError::Missing => "missing_heading",
            HeadingError::Ambiguous => "ambiguous_heading",
            HeadingError::NotFinite => "bad_heading",
        }
    }
}

impl Heading {
    /// Builds a heading from optional request fields, refusing none, both, or non-finite values.
    pub fn from_fields(yaw: Option<f64>, compass_deg: Option<f64>) -> Result<Self, HeadingError> {
        let h = match (yaw, compass_deg) {
            (Some(y), None) => Heading::Yaw(y),
            (None, Some(c)) => Heading::CompassDeg(c),
            (None, None) => return Err(HeadingError::Missing),
            (Some(_), Some(_)) => return Err(HeadingError::Ambiguous),
        };
        let v = match h {
            Heading::Yaw(v) | Heading::CompassDeg(v) => v,
        };
        if !v.is_finite() {
            return Err(HeadingError::NotFinite);
        }
        Ok(h)
    }

    /// The heading as ENU yaw in radians.
    pub fn yaw(&self) -> f64 {
        match *self {
            Heading::Yaw(y) => y,
            Heading::CompassDeg(c) => std::f64::consts::FRAC_PI_2 - c.to_radians(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exactly_one_finite_field_makes_a_heading() {
        assert_eq!(Heading::from_fields(Some(0.5), None), Ok(Heading::Yaw(0.5)));
        assert_eq!(Heading::from_fields(None, Some(90.0)), Ok(Heading::CompassDeg(90.0)));
        assert_eq!(Heading::from_fields(None, None), Err(HeadingError::Missing));
        assert_eq!(Heading::from_fields(Some(0.0), Some(0.0)), Err(HeadingError::Ambiguous));
        assert_eq!(Heading::from_fields(Some(f64::NAN), None), Err(HeadingError::NotFinite));
        assert_eq!(Heading::from_fields(None, Some(f64::INFINITY)).map_err(|e| e.code()), Err("bad_heading"));
        // Compass 90° (east) is ENU yaw 0; compass 0° (north) is yaw π/2.
        assert!(Heading::CompassDeg(90.0).yaw().abs() < 1e-12);
        assert!((Heading::CompassDeg(0.0).yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
