//! The Earth's field where the vehicle flies: the World Magnetic Model.
//!
//! # What it gives
//!
//! From the GNSS position and the UTC date, [`EarthField::at`] evaluates the
//! World Magnetic Model (WMM2025 for 2025–2029, WMM2020 for 2020–2024, both
//! from the [`world_magnetic_model`] crate, `no_std`, `f32`) and returns the
//! field in the navigation frame (NED, gauss), with its strength `F`,
//! inclination `I` (dip, positive down), declination `D` (true = magnetic +
//! `D`, east positive) and their 1-sigma uncertainties from the model's own
//! error model. The body-frame compass of a level vehicle facing north reads
//! `(F cos I, 0, F sin I)`, plus hard iron.
//!
//! The pipeline takes its declination from it (unless the configuration
//! fixes one), and keeps it for the diagnostics.
//!
//! Measured on the shared recorded flights, and why a hard-iron estimator
//! must not take the model's strength as a prior: the magnitude of the
//! autopilot-calibrated field differs from the WMM strength by -41 % to
//! +7 % (the Erle PXF's internal compass reads 18–41 % weak, a CubeOrange
//! 11–13 % weak): sensor gains are that far off. The inclination, a ratio,
//! agrees far better (2–3 deg on most flights, 5–8 deg on the worst), so it
//! is the model quantity an estimator can lean on.
//!
//! # Outside the model's dates
//!
//! The bundled models cover 2020-01-01 to 2029-12-31. A date outside is
//! evaluated at the nearest covered day, and every uncertainty grows with the
//! years out by a bound on the secular variation (the field's yearly change):
//! [`SV_STRENGTH_G_PER_YEAR`] (150 nT a year, above the largest rate of `F` on
//! the globe outside the South Atlantic anomaly's centre), [`SV_ANGLE_RAD_PER_YEAR`]
//! (0.2 deg a year for inclination, and for declination away from the poles).
//! A 2014 flight thus gets the 2020 field with `F` known to about 1 %,
//! which is still far tighter than a hard-iron estimate needs;
//! [`EarthField::years_outside`] says how far out the date was.
//!
//! # Local anomaly
//!
//! The WMM is a model of the core field: the crust, buildings and the ground
//! add a local anomaly, typically a few hundred nT in the open and up to a
//! few per cent of `F` near steel or over magnetic rock. The model's
//! uncertainty does not include it: a user of the strength or inclination
//! must allow for it.
//!
//! # Cost
//!
//! One evaluation is a degree-12 spherical-harmonic synthesis (about 90
//! coefficients and their rates) with a handful of libm `sin`/`cos` calls:
//! on a Cortex-M4F 13 760 instructions and 676 bytes of stack, with 14.0
//! KiB of code and 4.4 KiB of tables in flash (`benches/cortex-m/run.sh`
//! measures it). That is far too dear for every IMU tick, and cheap once a
//! minute. The pipeline never
//! evaluates it in `step`: the caller does, from the GNSS task, when the
//! vehicle has moved (see [`EarthField::needs_update`]), and hands the result
//! to [`crate::pipeline::CompassPipeline::set_earth_field`].

use crate::frame::Vec3;
use world_magnetic_model::GeomagneticField;
use world_magnetic_model::time::{Date, Month};
use world_magnetic_model::uom::si::angle::{degree, radian};
use world_magnetic_model::uom::si::f32::{Angle, Length};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::uom::si::magnetic_flux_density::gauss;

/// Bound on the yearly change of the field strength used outside the
/// model's dates, gauss per year (150 nT/yr).
pub const SV_STRENGTH_G_PER_YEAR: f32 = 0.0015;

/// Bound on the yearly change of inclination and declination used outside
/// the model's dates, rad per year (0.2 deg/yr).
pub const SV_ANGLE_RAD_PER_YEAR: f32 = 0.2 * core::f32::consts::PI / 180.0;

/// First and last year the bundled models cover.
pub const MODEL_YEARS: (i32, i32) = (2020, 2029);

/// Distance from the last evaluation beyond which the field is evaluated
/// again, m. The WMM field changes by well under 0.1 % and 0.1 deg over
/// 5 km except near the magnetic poles.
pub const REEVALUATE_DISTANCE_M: f32 = 5_000.0;

/// A GNSS position, WGS-84.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GeoPosition {
    /// Latitude, degrees, north positive, in [-90, 90].
    pub latitude_deg: f32,
    /// Longitude, degrees, east positive, in [-180, 180].
    pub longitude_deg: f32,
    /// Altitude, m. Above the ellipsoid strictly; mean sea level is close
    /// enough (the geoid is within about 100 m of it, which moves the field
    /// by less than 0.01 %). From -1 km to 850 km.
    pub altitude_m: f32,
}

impl GeoPosition {
    /// Approximate ground distance to `other`, m (equirectangular, good to
    /// a few per cent at the distances that matter here).
    pub fn distance_m(&self, other: &Self) -> f32 {
        const M_PER_DEG: f32 = 111_195.0;
        let lat = 0.5 * (self.latitude_deg + other.latitude_deg);
        let c = libm::cosf(lat.to_radians());
        let dn = (self.latitude_deg - other.latitude_deg) * M_PER_DEG;
        let mut dlon = self.longitude_deg - other.longitude_deg;
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        let de = dlon * M_PER_DEG * c;
        libm::sqrtf(dn * dn + de * de)
    }
}

/// A UTC calendar date.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CalendarDate {
    /// Year, e.g. 2026.
    pub year: i32,
    /// Month, 1 to 12.
    pub month: u8,
    /// Day of the month, 1 to 31.
    pub day: u8,
}

/// Why the field could not be evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum EarthFieldError {
    /// Latitude or longitude not finite or out of range.
    BadPosition,
    /// Altitude not finite or outside -1 km to 850 km.
    BadAltitude,
    /// Not a calendar date (month 13, 30 February, ...).
    BadDate,
}

impl core::fmt::Display for EarthFieldError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::BadPosition => "latitude or longitude out of range",
            Self::BadAltitude => "altitude out of range",
            Self::BadDate => "not a calendar date",
        })
    }
}

impl core::error::Error for EarthFieldError {}

/// The model's field at one place and date.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct EarthField {
    /// The field, NED (north, east, down), gauss.
    pub ned_g: Vec3,
    /// Strength `F = |ned_g|`, gauss.
    pub strength_g: f32,
    /// Inclination (dip), rad, positive when the field points down.
    pub inclination_rad: f32,
    /// Declination, rad: true heading = magnetic heading + declination.
    pub declination_rad: f32,
    /// 1-sigma uncertainty of the strength, gauss.
    pub strength_sigma_g: f32,
    /// 1-sigma uncertainty of the inclination, rad.
    pub inclination_sigma_rad: f32,
    /// 1-sigma uncertainty of the declination, rad.
    pub declination_sigma_rad: f32,
    /// Years between the date asked for and the nearest date the models
    /// cover (0 inside 2020–2029); the uncertainties include it.
    pub years_outside: f32,
    /// Where it was evaluated.
    pub position: GeoPosition,
}

impl EarthField {
    /// Evaluates the World Magnetic Model (see the module docs).
    pub fn at(position: GeoPosition, date: CalendarDate) -> Result<Self, EarthFieldError> {
        let GeoPosition {
            latitude_deg: lat,
            longitude_deg: lon,
            altitude_m: alt,
        } = position;
        if !(lat.is_finite()
            && lon.is_finite()
            && (-90.0..=90.0).contains(&lat)
            && (-180.0..=180.0).contains(&lon))
        {
            return Err(EarthFieldError::BadPosition);
        }
        if !(alt.is_finite() && (-1_000.0..=850_000.0).contains(&alt)) {
            return Err(EarthFieldError::BadAltitude);
        }
        let month = Month::try_from(date.month).map_err(|_| EarthFieldError::BadDate)?;
        let asked = Date::from_calendar_date(date.year, month, date.day)
            .map_err(|_| EarthFieldError::BadDate)?;
        let (first, last) = MODEL_YEARS;
        let lo = Date::from_calendar_date(first, Month::January, 1)
            .map_err(|_| EarthFieldError::BadDate)?;
        let hi = Date::from_calendar_date(last, Month::December, 31)
            .map_err(|_| EarthFieldError::BadDate)?;
        let used = asked.clamp(lo, hi);
        let years_outside = ((asked - used).whole_days() as f32 / 365.25).abs();
        let f = GeomagneticField::new(
            Length::new::<meter>(alt),
            Angle::new::<degree>(lat),
            Angle::new::<degree>(lon),
            used,
        )
        .map_err(|_| EarthFieldError::BadPosition)?;
        let ned_g = Vec3::new(
            f.x().get::<gauss>(),
            f.y().get::<gauss>(),
            f.z().get::<gauss>(),
        );
        let grow = |sigma: f32, rate: f32| {
            libm::sqrtf(sigma * sigma + (rate * years_outside) * (rate * years_outside))
        };
        Ok(Self {
            ned_g,
            strength_g: f.f().get::<gauss>(),
            inclination_rad: f.inclination().get::<radian>(),
            declination_rad: f.declination().get::<radian>(),
            strength_sigma_g: grow(f.f_uncertainty().get::<gauss>(), SV_STRENGTH_G_PER_YEAR),
            inclination_sigma_rad: grow(
                f.inclination_uncertainty().get::<radian>(),
                SV_ANGLE_RAD_PER_YEAR,
            ),
            declination_sigma_rad: grow(
                f.declination_uncertainty().get::<radian>(),
                SV_ANGLE_RAD_PER_YEAR,
            ),
            years_outside,
            position,
        })
    }

    /// The vertical (down) component `F sin I`, gauss.
    pub fn down_g(&self) -> f32 {
        self.ned_g.z
    }

    /// `true` when `position` is far enough from where this field was
    /// evaluated ([`REEVALUATE_DISTANCE_M`]) that it should be evaluated
    /// again.
    pub fn needs_update(&self, position: &GeoPosition) -> bool {
        // A NaN distance (bad position) must not trigger an evaluation.
        self.position.distance_m(position) > REEVALUATE_DISTANCE_M
    }
}
