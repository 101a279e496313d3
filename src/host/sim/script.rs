//! What is flown and who steers: the pilot's [`Script`], its [`Segment`]s
//! (and the expansion of a scenario's script into them, [`Scenario::segments`]),
//! and [`Steering`].

use std::vec;
use std::vec::Vec;

use super::{Rng, Scenario};

/// Whose heading the simulated autopilot steers with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Steering {
    /// Its own raw compass, hard iron removed: motor interference and heading
    /// bias uncorrected all flight (what a recorded log looks like).
    OpenLoop,
    /// The heading passed to [`Simulator::step`](super::Simulator::step)
    /// (the pipeline's, in firmware).
    ClosedLoop,
}

/// What the pilot flies.
#[derive(Clone, Debug, PartialEq)]
pub enum Script {
    /// About 175 s: hover, yaw turns both ways, +-15 deg roll/pitch manoeuvres,
    /// four forward-and-back runs (`forward_only`) at four headings, mixed-stick
    /// turns, hover.
    Standard,
    /// [`Script::Standard`] with a climb and a descent at 3 m/s after each
    /// of its four turns (and 3 s of hover before the run), about 200 s: the
    /// collective changes with the climb rate, as in every real flight, so
    /// that an in-flight motor learner has something to learn from.
    StandardClimbs,
    /// Hover 1 s, then yaw at 30 deg/s for 59 s (the paper's Fig. 6 case).
    PaperHardIron,
    /// Nose north, two forward-and-back runs (the paper's Fig. 8 case), about 45 s.
    PaperYawBias,
    /// Hover without any rotation command.
    Hover {
        /// Duration, s.
        duration_s: f64,
    },
    /// Level yaw turns only, 90 s.
    YawOnly,
    /// About 300 s of turns at 10-20 deg of tilt: full turns both ways
    /// with roll and pitch manoeuvres, and turns flown forward with the
    /// nose yawing, after 8 s of hover.
    TiltedTurns,
    /// The ground test of paper Fig. 2: still and level, each motor ramped up
    /// and down slowly while the others stay stopped, baselines at both ends.
    MotorRamp,
    /// Explicit segments.
    Segments(Vec<Segment>),
}

/// One piece of a flight script.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Duration, s.
    pub duration_s: f64,
    /// Pilot forward velocity command, m/s (body frame).
    pub forward_m_s: f64,
    /// Pilot right velocity command, m/s (body frame).
    pub right_m_s: f64,
    /// Pilot yaw-rate command, rad/s (clockwise positive).
    pub yaw_rate_rad_s: f64,
    /// Reported `forward_only` flag.
    pub forward_only: bool,
    /// Roll/pitch manoeuvre amplitude, rad: when non-zero the tilt follows a
    /// sine pattern (attitude mode) instead of the velocity loop.
    pub wobble_rad: f64,
    /// Pilot climb-rate command, m/s (up positive). The vertical loop
    /// accelerates at up to 3 m/s^2, so the collective thrust, and with it
    /// the motor currents, change while the climb rate does.
    pub climb_m_s: f64,
}

impl Segment {
    /// Hover (no command) for `duration_s`.
    pub fn hover(duration_s: f64) -> Self {
        Self {
            duration_s,
            forward_m_s: 0.0,
            right_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
            forward_only: false,
            wobble_rad: 0.0,
            climb_m_s: 0.0,
        }
    }

    /// Climb (`speed` > 0) or descend at `speed_m_s` for `duration_s`.
    pub fn climb(speed_m_s: f64, duration_s: f64) -> Self {
        Self {
            climb_m_s: speed_m_s,
            ..Self::hover(duration_s)
        }
    }

    /// Turn by `angle_rad` at `rate_rad_s` (positive rate).
    pub fn turn(angle_rad: f64, rate_rad_s: f64) -> Self {
        Self {
            yaw_rate_rad_s: rate_rad_s.abs() * angle_rad.signum(),
            ..Self::hover(angle_rad.abs() / rate_rad_s.abs().max(1e-3))
        }
    }

    /// The opening of the standard flight (43 s): hover, a full yaw turn each
    /// way at 30 deg/s, then 14 s of +-15 deg roll and pitch manoeuvres with a
    /// slow yaw, and a short hover.
    pub fn opening() -> Vec<Self> {
        let deg = |d: f64| d.to_radians();
        vec![
            Self::hover(8.0),
            Self::turn(deg(360.0), deg(30.0)),
            Self::hover(4.0),
            Self::turn(deg(-360.0), deg(30.0)),
            Self::hover(2.0),
            Self {
                wobble_rad: deg(15.0),
                yaw_rate_rad_s: deg(10.0),
                ..Self::hover(14.0)
            },
            Self::hover(3.0),
        ]
    }

    /// Forward (`speed` > 0) or backward run with the pitch stick alone.
    pub fn run(speed_m_s: f64, duration_s: f64) -> Self {
        Self {
            forward_m_s: speed_m_s,
            forward_only: true,
            ..Self::hover(duration_s)
        }
    }
}

impl Scenario {
    /// The flight segments of this scenario's script (empty for the ground test).
    pub fn segments(&self) -> Vec<Segment> {
        let deg = |d: f64| d.to_radians();
        match &self.script {
            Script::Segments(s) => s.clone(),
            Script::MotorRamp => Vec::new(),
            Script::Hover { duration_s } => vec![Segment::hover(*duration_s)],
            Script::PaperHardIron => vec![
                Segment::hover(1.0),
                Segment::turn(deg(30.0 * 59.0), deg(30.0)),
            ],
            Script::PaperYawBias => {
                let mut v = vec![Segment::hover(5.0)];
                for _ in 0..2 {
                    v.extend([
                        Segment::run(5.0, 6.0),
                        Segment::run(0.0, 4.0),
                        Segment::run(-5.0, 6.0),
                        Segment::run(0.0, 4.0),
                    ]);
                }
                v.push(Segment::hover(2.0));
                v
            }
            Script::YawOnly => vec![
                Segment::hover(2.0),
                Segment::turn(deg(720.0), deg(30.0)),
                Segment::hover(2.0),
                Segment::turn(deg(-720.0), deg(45.0)),
                Segment::hover(2.0),
                Segment::turn(deg(540.0), deg(20.0)),
                Segment::hover(2.0),
            ],
            Script::TiltedTurns => {
                let mut v = vec![Segment::hover(8.0)];
                for i in 0..6 {
                    let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                    v.extend([
                        Segment {
                            wobble_rad: deg(10.0 + 5.0 * f64::from(i % 3)),
                            yaw_rate_rad_s: sign * deg(30.0),
                            ..Segment::hover(24.0)
                        },
                        Segment {
                            forward_m_s: 6.0,
                            yaw_rate_rad_s: -sign * deg(20.0),
                            ..Segment::hover(18.0)
                        },
                        Segment::hover(3.0),
                    ]);
                }
                v.push(Segment::hover(5.0));
                v
            }
            Script::Standard | Script::StandardClimbs => {
                let climbs = self.script == Script::StandardClimbs;
                let mut rng = Rng::new(self.seed ^ 0x5C21);
                let mut v = Segment::opening();
                for _ in 0..4 {
                    let turn = rng.range(60.0, 150.0) * rng.sign();
                    v.push(Segment::turn(deg(turn), deg(45.0)));
                    if climbs {
                        v.extend([Segment::climb(3.0, 2.0), Segment::climb(-3.0, 2.0)]);
                    }
                    v.extend([
                        Segment::hover(3.0),
                        Segment::run(5.0, 6.0),
                        Segment::run(0.0, 4.0),
                        Segment::run(-5.0, 6.0),
                        Segment::run(0.0, 4.0),
                    ]);
                }
                v.extend([
                    Segment {
                        forward_m_s: 4.0,
                        right_m_s: 1.0,
                        yaw_rate_rad_s: deg(20.0),
                        ..Segment::hover(15.0)
                    },
                    Segment::hover(10.0),
                ]);
                v
            }
        }
    }
}
