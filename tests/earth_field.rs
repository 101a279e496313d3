//! The World Magnetic Model against NOAA's published WMM2025 test values,
//! and the behaviour outside the model's dates.
// The published values are quoted as NOAA prints them.
#![allow(clippy::excessive_precision)]

use multirotor_compass::experts::earth_field::{
    CalendarDate, EarthField, EarthFieldError, GeoPosition, SV_STRENGTH_G_PER_YEAR,
};

/// NOAA's WMM2025 test values (published with WMM2025.COF): decimal year,
/// height above the ellipsoid (km), latitude, longitude (deg), declination,
/// inclination (deg), north, east, down (nT).
#[rustfmt::skip]
/// year, height km, lat, lon, D, I (deg), X, Y, Z (nT)
type TestValue = (f32, f32, f32, f32, f32, f32, f32, f32, f32);

const WMM2025_TEST_VALUES: [TestValue; 11] = [
    (
        2025.0,
        28.0,
        89.0,
        -121.0,
        -99.77,
        88.47,
        -255.388723,
        -1482.460628,
        56194.288771,
    ),
    (
        2025.0,
        48.0,
        80.0,
        -96.0,
        -29.91,
        87.77,
        1875.982280,
        -1079.269389,
        55623.044051,
    ),
    (
        2025.0,
        54.0,
        82.0,
        87.0,
        54.89,
        87.68,
        1324.336929,
        1883.428620,
        56740.772059,
    ),
    (
        2025.0,
        65.0,
        43.0,
        93.0,
        0.50,
        64.10,
        24299.852822,
        210.517066,
        50037.923998,
    ),
    (
        2025.0,
        51.0,
        -33.0,
        109.0,
        -5.49,
        -67.50,
        21737.778822,
        -2090.274098,
        -52710.003920,
    ),
    (
        2025.0,
        39.0,
        -59.0,
        -8.0,
        -15.75,
        -58.55,
        14358.095523,
        -4049.107540,
        -24389.086374,
    ),
    (
        2025.0,
        3.0,
        -50.0,
        -103.0,
        27.96,
        -54.89,
        19526.532799,
        10362.990980,
        -31437.562789,
    ),
    (
        2025.0,
        94.0,
        -29.0,
        -110.0,
        15.74,
        -38.25,
        23275.471080,
        6559.046509,
        -19063.605287,
    ),
    (
        2025.0,
        66.0,
        14.0,
        143.0,
        -0.19,
        12.82,
        35003.441364,
        -116.624818,
        7966.315182,
    ),
    (
        2025.0,
        18.0,
        0.0,
        21.0,
        1.29,
        -26.06,
        29274.811882,
        659.800118,
        -14316.722540,
    ),
    (
        2025.5,
        6.0,
        -36.0,
        -137.0,
        20.28,
        -52.11,
        23781.930678,
        8786.698927,
        -32577.518648,
    ),
];

fn date_of(year: f32) -> CalendarDate {
    // The published points are at 2025.0 and 2025.5 (1 January, 2 July).
    if year == 2025.0 {
        CalendarDate {
            year: 2025,
            month: 1,
            day: 1,
        }
    } else {
        CalendarDate {
            year: 2025,
            month: 7,
            day: 2,
        }
    }
}

#[test]
fn wmm2025_official_test_values() {
    let mut worst_nt: f32 = 0.0;
    let mut worst_deg: f32 = 0.0;
    for &(year, h_km, lat, lon, d, i, x, y, z) in &WMM2025_TEST_VALUES {
        let pos = GeoPosition {
            latitude_deg: lat,
            longitude_deg: lon,
            altitude_m: h_km * 1000.0,
        };
        let f = EarthField::at(pos, date_of(year)).expect("inside the model");
        assert_eq!(f.years_outside, 0.0);
        for (got, want) in [(f.ned_g.x, x), (f.ned_g.y, y), (f.ned_g.z, z)] {
            let err_nt = (got * 1e5 - want).abs();
            worst_nt = worst_nt.max(err_nt);
            assert!(
                err_nt < 50.0,
                "({lat}, {lon}): {} nT against {want}",
                got * 1e5
            );
        }
        // Declination is published to 0.01 deg; where the horizontal field is
        // weak (the 80-89 deg rows) f32 still holds it to 0.1 deg.
        let d_err = (f.declination_rad.to_degrees() - d).abs();
        worst_deg = worst_deg.max(d_err);
        assert!(
            d_err < 0.1,
            "({lat}, {lon}): declination {} against {d}",
            f.declination_rad.to_degrees()
        );
        let i_err = (f.inclination_rad.to_degrees() - i).abs();
        worst_deg = worst_deg.max(i_err);
        assert!(
            i_err < 0.1,
            "({lat}, {lon}): inclination {} against {i}",
            f.inclination_rad.to_degrees()
        );
        let strength = libm::sqrtf(x * x + y * y + z * z) * 1e-5;
        assert!((f.strength_g - strength).abs() < 5e-4);
        assert!((f.down_g() - z * 1e-5).abs() < 5e-4);
        assert!(f.strength_sigma_g > 0.0 && f.strength_sigma_g < 0.005);
    }
    println!(
        "WMM2025 test values: worst field error {worst_nt:.2} nT, worst angle error {worst_deg:.3} deg"
    );
}

#[test]
fn outside_the_model_dates_the_uncertainty_grows() {
    let pos = GeoPosition {
        latitude_deg: 42.85,
        longitude_deg: -2.69,
        altitude_m: 530.0,
    };
    let inside = EarthField::at(
        pos,
        CalendarDate {
            year: 2020,
            month: 1,
            day: 1,
        },
    )
    .unwrap();
    let before = EarthField::at(
        pos,
        CalendarDate {
            year: 2014,
            month: 12,
            day: 15,
        },
    )
    .unwrap();
    assert!(
        (before.years_outside - 5.05).abs() < 0.02,
        "{}",
        before.years_outside
    );
    // The field is the one at the edge of the model...
    assert_eq!(before.ned_g, inside.ned_g);
    // ...with the uncertainty the secular variation allows over five years.
    let grown = libm::sqrtf(
        inside.strength_sigma_g.powi(2) + (SV_STRENGTH_G_PER_YEAR * before.years_outside).powi(2),
    );
    assert!((before.strength_sigma_g - grown).abs() < 1e-6);
    assert!(before.inclination_sigma_rad > inside.inclination_sigma_rad + 0.01);
    let after = EarthField::at(
        pos,
        CalendarDate {
            year: 2031,
            month: 1,
            day: 1,
        },
    )
    .unwrap();
    assert!((after.years_outside - 1.0).abs() < 0.01);
}

#[test]
fn bad_inputs_are_errors() {
    let ok = GeoPosition {
        latitude_deg: 10.0,
        longitude_deg: 20.0,
        altitude_m: 0.0,
    };
    let date = CalendarDate {
        year: 2026,
        month: 6,
        day: 1,
    };
    for (pos, err) in [
        (
            GeoPosition {
                latitude_deg: f32::NAN,
                ..ok
            },
            EarthFieldError::BadPosition,
        ),
        (
            GeoPosition {
                latitude_deg: 91.0,
                ..ok
            },
            EarthFieldError::BadPosition,
        ),
        (
            GeoPosition {
                longitude_deg: -180.5,
                ..ok
            },
            EarthFieldError::BadPosition,
        ),
        (
            GeoPosition {
                longitude_deg: f32::INFINITY,
                ..ok
            },
            EarthFieldError::BadPosition,
        ),
        (
            GeoPosition {
                altitude_m: -2000.0,
                ..ok
            },
            EarthFieldError::BadAltitude,
        ),
        (
            GeoPosition {
                altitude_m: f32::NAN,
                ..ok
            },
            EarthFieldError::BadAltitude,
        ),
    ] {
        assert_eq!(EarthField::at(pos, date), Err(err));
    }
    for date in [
        CalendarDate {
            year: 2026,
            month: 13,
            day: 1,
        },
        CalendarDate {
            year: 2026,
            month: 2,
            day: 30,
        },
        CalendarDate {
            year: 2026,
            month: 0,
            day: 1,
        },
    ] {
        assert_eq!(EarthField::at(ok, date), Err(EarthFieldError::BadDate));
    }
}

#[test]
fn re_evaluation_distance() {
    let a = GeoPosition {
        latitude_deg: 42.85,
        longitude_deg: -2.69,
        altitude_m: 530.0,
    };
    let f = EarthField::at(
        a,
        CalendarDate {
            year: 2026,
            month: 1,
            day: 1,
        },
    )
    .unwrap();
    let near = GeoPosition {
        latitude_deg: 42.88,
        ..a
    }; // 3.3 km north
    let far = GeoPosition {
        longitude_deg: -2.61,
        ..a
    }; // 6.5 km east
    assert!(
        (a.distance_m(&near) - 3336.0).abs() < 30.0,
        "{}",
        a.distance_m(&near)
    );
    assert!(
        (a.distance_m(&far) - 6524.0).abs() < 70.0,
        "{}",
        a.distance_m(&far)
    );
    assert!(!f.needs_update(&near));
    assert!(f.needs_update(&far));
    assert!(!f.needs_update(&GeoPosition {
        latitude_deg: f32::NAN,
        ..a
    }));
    // Across the antimeridian the short way round.
    let w = GeoPosition {
        latitude_deg: 0.0,
        longitude_deg: 179.99,
        altitude_m: 0.0,
    };
    let e = GeoPosition {
        latitude_deg: 0.0,
        longitude_deg: -179.99,
        altitude_m: 0.0,
    };
    assert!((w.distance_m(&e) - 2224.0).abs() < 20.0);
}
