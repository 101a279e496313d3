//! PX4's compass calibration as the log's parameters hold it: the
//! `CAL_MAGn_*` of one device, and PX4's rotation enum as matrices.

use std::format;
use std::string::String;

use super::topics::Params;
use crate::host::import::ImportError;

/// PX4's rotation enum (`src/lib/conversion/rotation.h`) as roll, pitch, yaw
/// in degrees, for the values whose definition is the same across releases.
fn rotation_deg(r: i64) -> Option<[f64; 3]> {
    const TABLE: [[f64; 3]; 26] = [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 45.0],
        [0.0, 0.0, 90.0],
        [0.0, 0.0, 135.0],
        [0.0, 0.0, 180.0],
        [0.0, 0.0, 225.0],
        [0.0, 0.0, 270.0],
        [0.0, 0.0, 315.0],
        [180.0, 0.0, 0.0],
        [180.0, 0.0, 45.0],
        [180.0, 0.0, 90.0],
        [180.0, 0.0, 135.0],
        [0.0, 180.0, 0.0],
        [180.0, 0.0, 225.0],
        [180.0, 0.0, 270.0],
        [180.0, 0.0, 315.0],
        [90.0, 0.0, 0.0],
        [90.0, 0.0, 45.0],
        [90.0, 0.0, 90.0],
        [90.0, 0.0, 135.0],
        [270.0, 0.0, 0.0],
        [270.0, 0.0, 45.0],
        [270.0, 0.0, 90.0],
        [270.0, 0.0, 135.0],
        [0.0, 270.0, 0.0],
        [0.0, 90.0, 0.0],
    ];
    usize::try_from(r).ok().and_then(|i| TABLE.get(i).copied())
}

type Mat = [[f64; 3]; 3];

/// `Rz(yaw) Ry(pitch) Rx(roll)`, angles in degrees: sensor to body.
fn dcm(e: [f64; 3]) -> Mat {
    let [r, p, y] = e.map(f64::to_radians);
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ]
}

fn mat_mul(a: &Mat, b: &Mat) -> Mat {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// `r s r^T`: the matrix `s` of a sensor's axes in the frame `r` turns them
/// to.
pub(super) fn similar(r: &Mat, s: &Mat) -> Mat {
    let rt = core::array::from_fn(|i| core::array::from_fn(|j| r[j][i]));
    mat_mul(&mat_mul(r, s), &rt)
}

pub(super) fn apply(m: &Mat, v: [f64; 3]) -> [f64; 3] {
    m.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

/// The calibration PX4 holds for one device: `CAL_MAGn_*` whose `ID` matches.
pub(super) struct MagCal {
    pub(super) index: usize,
    pub(super) rot: Mat,
    pub(super) rot_from: String,
    pub(super) off: [f64; 3],
    pub(super) scale: Mat,
}

pub(super) fn mag_cal(p: &Params, device: u32) -> Result<Option<MagCal>, ImportError> {
    let Some(n) = (0..4).find(|n| p.get(&format!("CAL_MAG{n}_ID")) == Some(device as f64)) else {
        return Ok(None);
    };
    let g = |k: &str, d: f64| p.get(&format!("CAL_MAG{n}_{k}")).unwrap_or(d);
    let rot_param = g("ROT", -1.0) as i64;
    let (rot, rot_from) = if rot_param < 0 {
        // An internal compass turns with the board.
        let board = p.get("SENS_BOARD_ROT").unwrap_or(0.0) as i64;
        let r = rotation_deg(board).ok_or_else(|| {
            ImportError::new(format!(
                "SENS_BOARD_ROT={board}: a rotation this importer does not know; \
                 import the calibrated field instead"
            ))
        })?;
        let off = [
            p.get("SENS_BOARD_X_OFF").unwrap_or(0.0),
            p.get("SENS_BOARD_Y_OFF").unwrap_or(0.0),
            p.get("SENS_BOARD_Z_OFF").unwrap_or(0.0),
        ];
        (
            mat_mul(&dcm(off), &dcm(r)),
            format!(
                "internal (CAL_MAG{n}_ROT=-1): SENS_BOARD_ROT={board} with SENS_BOARD_X/Y/Z_OFF=({},{},{}) deg",
                off[0], off[1], off[2]
            ),
        )
    } else {
        let r = rotation_deg(rot_param).ok_or_else(|| {
            ImportError::new(format!(
                "CAL_MAG{n}_ROT={rot_param}: a rotation this importer does not know; \
                 import the calibrated field instead"
            ))
        })?;
        (dcm(r), format!("CAL_MAG{n}_ROT={rot_param}"))
    };
    let (sx, sy, sz) = (g("XSCALE", 1.0), g("YSCALE", 1.0), g("ZSCALE", 1.0));
    let (oxy, oxz, oyz) = (g("XODIAG", 0.0), g("YODIAG", 0.0), g("ZODIAG", 0.0));
    Ok(Some(MagCal {
        index: n,
        rot,
        rot_from,
        off: [g("XOFF", 0.0), g("YOFF", 0.0), g("ZOFF", 0.0)],
        scale: [[sx, oxy, oxz], [oxy, sy, oyz], [oxz, oyz, sz]],
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations() {
        let r = dcm(rotation_deg(2).unwrap());
        let v = apply(&r, [1.0, 0.0, 0.0]);
        // Yaw 90: sensor x points to body y.
        assert!((v[1] - 1.0).abs() < 1e-12 && v[0].abs() < 1e-12);
        assert!(rotation_deg(26).is_none());
        assert!(rotation_deg(-1).is_none());
    }
}
