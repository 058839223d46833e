//! Fault schedules for simulated missions (`skyframe sim --faults`).
//!
//! Contract: a [`FaultSchedule`] is a list of time windows on the mission
//! clock (seconds from tick 0), each a packet-loss window (the drone receives
//! no commands and the loop no telemetry), a detection drop-out (no detection
//! frames reach the loop), a pose loss (no pose reaches the loop) or a gust (a
//! constant world-frame acceleration on the airframe; overlapping gusts add).
//! It is parsed from strict TOML ([`FaultSchedule::from_toml_str`]: unknown
//! keys, non-finite numbers, negative starts, non-positive durations and gusts
//! above [`MAX_GUST_M_S2`] are errors naming the field) or drawn from a seed
//! ([`FaultSchedule::random`], its own ChaCha8 stream). Pure; the link
//! (`link::SimLink`) applies it between the drone and the loop.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The strongest gust a schedule may hold, per axis, m/s².
pub const MAX_GUST_M_S2: f64 = 5.0;

/// A bad fault schedule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    #[error("fault schedule: {0}")]
    Toml(String),
    #[error("fault schedule: {field} = {value} is invalid: {reason}")]
    Invalid {
        field: String,
        value: f64,
        reason: &'static str,
    },
}

/// One window of the mission clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub start_s: f64,
    pub duration_s: f64,
}

impl Window {
    /// Whether `t_s` lies in `[start, start + duration)`.
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.start_s + self.duration_s
    }

    fn validate(&self, field: &str) -> Result<(), FaultError> {
        let invalid = |name: &str, value: f64, reason| FaultError::Invalid {
            field: format!("{field}.{name}"),
            value,
            reason,
        };
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            return Err(invalid("start_s", self.start_s, "must be finite and >= 0"));
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(invalid(
                "duration_s",
                self.duration_s,
                "must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// A gust: a constant world-frame horizontal acceleration over a window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gust {
    pub start_s: f64,
    pub duration_s: f64,
    /// World x, y, m/s².
    pub acceleration_m_s2: [f64; 2],
}

/// Every fault of one mission.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultSchedule {
    pub packet_loss: Vec<Window>,
    pub detection_dropout: Vec<Window>,
    pub pose_loss: Vec<Window>,
    pub gust: Vec<Gust>,
}

/// What is faulty at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActiveFaults {
    pub packet_loss: bool,
    pub detection_dropout: bool,
    pub pose_loss: bool,
    pub gust_m_s2: [f64; 2],
}

impl FaultSchedule {
    /// Parses and checks a schedule.
    pub fn from_toml_str(text: &str) -> Result<Self, FaultError> {
        let schedule: Self =
            toml::from_str(text).map_err(|e| FaultError::Toml(e.message().trim().to_string()))?;
        schedule.validate()?;
        Ok(schedule)
    }

    /// Checks every window and gust.
    pub fn validate(&self) -> Result<(), FaultError> {
        for (name, windows) in [
            ("packet_loss", &self.packet_loss),
            ("detection_dropout", &self.detection_dropout),
            ("pose_loss", &self.pose_loss),
        ] {
            for (i, w) in windows.iter().enumerate() {
                w.validate(&format!("{name}[{i}]"))?;
            }
        }
        for (i, g) in self.gust.iter().enumerate() {
            let field = format!("gust[{i}]");
            Window {
                start_s: g.start_s,
                duration_s: g.duration_s,
            }
            .validate(&field)?;
            for (k, &a) in g.acceleration_m_s2.iter().enumerate() {
                if !(a.is_finite() && a.abs() <= MAX_GUST_M_S2) {
                    return Err(FaultError::Invalid {
                        field: format!("{field}.acceleration_m_s2[{k}]"),
                        value: a,
                        reason: "must be finite and at most 5 m/s² in magnitude",
                    });
                }
            }
        }
        Ok(())
    }

    /// No faults at all.
    pub fn is_empty(&self) -> bool {
        self.packet_loss.is_empty()
            && self.detection_dropout.is_empty()
            && self.pose_loss.is_empty()
            && self.gust.is_empty()
    }

    /// The random schedule of `seed`: within the first 90 s of the mission,
    /// two packet-loss windows of 0.2–3 s, two detection drop-outs of 0.5–4 s,
    /// two pose losses of 0.2–2.5 s and three gusts of 1–5 s with up to
    /// 1 m/s² per axis.
    pub fn random(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Its own stream: the sensors use streams 1 and 2 of the same seed.
        rng.set_stream(7);
        let mut windows = |n: usize, min_s: f64, max_s: f64| -> Vec<Window> {
            (0..n)
                .map(|_| Window {
                    start_s: rng.random_range(5.0..90.0),
                    duration_s: rng.random_range(min_s..max_s),
                })
                .collect()
        };
        let packet_loss = windows(2, 0.2, 3.0);
        let detection_dropout = windows(2, 0.5, 4.0);
        let pose_loss = windows(2, 0.2, 2.5);
        let gust = (0..3)
            .map(|_| Gust {
                start_s: rng.random_range(0.0..90.0),
                duration_s: rng.random_range(1.0..5.0),
                acceleration_m_s2: [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)],
            })
            .collect();
        Self {
            packet_loss,
            detection_dropout,
            pose_loss,
            gust,
        }
    }

    /// What is faulty at `t_s`.
    pub fn at(&self, t_s: f64) -> ActiveFaults {
        let any = |w: &[Window]| w.iter().any(|w| w.contains(t_s));
        let mut gust_m_s2 = [0.0; 2];
        for g in &self.gust {
            let window = Window {
                start_s: g.start_s,
                duration_s: g.duration_s,
            };
            if window.contains(t_s) {
                gust_m_s2[0] += g.acceleration_m_s2[0];
                gust_m_s2[1] += g.acceleration_m_s2[1];
            }
        }
        ActiveFaults {
            packet_loss: any(&self.packet_loss),
            detection_dropout: any(&self.detection_dropout),
            pose_loss: any(&self.pose_loss),
            gust_m_s2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_schedule_parses_and_answers_by_time() {
        let text = r#"
            [[packet_loss]]
            start_s = 10.0
            duration_s = 2.0
            [[pose_loss]]
            start_s = 1.0
            duration_s = 0.5
            [[gust]]
            start_s = 0.0
            duration_s = 3.0
            acceleration_m_s2 = [0.5, -0.25]
            [[gust]]
            start_s = 2.0
            duration_s = 3.0
            acceleration_m_s2 = [0.25, 0.0]
        "#;
        let s = FaultSchedule::from_toml_str(text).unwrap();
        assert!(s.at(10.0).packet_loss && s.at(11.99).packet_loss);
        assert!(!s.at(12.0).packet_loss && !s.at(9.99).packet_loss);
        assert!(s.at(1.2).pose_loss && !s.at(1.5).pose_loss);
        assert!(!s.at(5.0).detection_dropout);
        assert_eq!(s.at(1.0).gust_m_s2, [0.5, -0.25]);
        assert_eq!(s.at(2.5).gust_m_s2, [0.75, -0.25]);
        assert_eq!(s.at(6.0).gust_m_s2, [0.0, 0.0]);
    }

    #[test]
    fn bad_schedules_name_the_field() {
        let cases = [
            (
                "[[pose_loss]]\nstart_s = nan\nduration_s = 1.0\n",
                "pose_loss[0].start_s",
            ),
            (
                "[[packet_loss]]\nstart_s = 1.0\nduration_s = 0.0\n",
                "packet_loss[0].duration_s",
            ),
            (
                "[[gust]]\nstart_s = 1.0\nduration_s = 1.0\nacceleration_m_s2 = [9.0, 0.0]\n",
                "gust[0].acceleration_m_s2[0]",
            ),
            ("[[rain]]\nstart_s = 1.0\n", "rain"),
            (
                "[[pose_loss]]\nstart_s = 1.0\nduration_s = 1.0\nextra = 2\n",
                "extra",
            ),
        ];
        for (text, field) in cases {
            let error = FaultSchedule::from_toml_str(text).unwrap_err().to_string();
            assert!(error.contains(field), "{text}: {error}");
        }
    }

    #[test]
    fn random_schedules_are_valid_seeded_and_differ_by_seed() {
        let a = FaultSchedule::random(3);
        a.validate().unwrap();
        assert_eq!(a, FaultSchedule::random(3));
        assert_ne!(a, FaultSchedule::random(4));
        assert_eq!((a.packet_loss.len(), a.gust.len()), (2, 3));
        for w in a.pose_loss {
            assert!((0.2..2.5).contains(&w.duration_s) && (5.0..90.0).contains(&w.start_s));
        }
        // A schedule round-trips through its own TOML.
        let b = FaultSchedule::random(9);
        let text = toml::to_string(&b).unwrap();
        assert_eq!(FaultSchedule::from_toml_str(&text).unwrap(), b);
    }

    proptest! {
        #[test]
        fn any_text_gives_a_schedule_or_an_error(text in ".{0,200}", start in -1e3f64..1e3, d in -10f64..10.0) {
            let _ = FaultSchedule::from_toml_str(&text);
            let t = format!("[[detection_dropout]]\nstart_s = {start:?}\nduration_s = {d:?}\n");
            match FaultSchedule::from_toml_str(&t) {
                Ok(s) => prop_assert!(start >= 0.0 && d > 0.0 && s.detection_dropout.len() == 1),
                Err(_) => prop_assert!(start < 0.0 || d <= 0.0),
            }
        }
    }
}
