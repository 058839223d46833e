//! Fault injection for the emulator's link, pure and seeded.
//!
//! Contract: [`FaultInjector::route`] decides, for one datagram handed over
//! at `now`, when (and how many times) it reaches the other side: never
//! during a link cut (`cut_at_s` for `cut_for_s`, forever when that is
//! `None`) nor when the loss draw hits; otherwise after `delay_ms`, a second
//! copy when the duplication draw hits, and `reorder_extra_ms` later when the
//! reorder draw hits (so datagrams sent just after it overtake it). Draws
//! come from a `ChaCha8Rng` seeded by the caller, one stream per direction,
//! so the same seed and the same traffic give the same faults. Percentages
//! are checked: finite and within 0–100.

use std::time::Duration;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The faults of one emulator run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkFaults {
    /// Chance that a datagram is dropped, % (each direction).
    pub loss_pct: f64,
    /// Added one-way delay.
    pub delay_ms: u64,
    /// Chance that a datagram arrives twice, %.
    pub duplicate_pct: f64,
    /// Chance that a datagram is held back by `reorder_extra_ms`, %.
    pub reorder_pct: f64,
    pub reorder_extra_ms: u64,
    /// From this time on (emulator clock, s) nothing passes ...
    pub cut_at_s: Option<f64>,
    /// ... for this long (s); `None`: for good.
    pub cut_for_s: Option<f64>,
}

/// A [`LinkFaults`] value out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultsError {
    #[error("`{field}` = {value} must be a percentage in 0..=100")]
    Percentage { field: &'static str, value: f64 },
    #[error("`{field}` = {value} must be a finite number of seconds ≥ 0")]
    Seconds { field: &'static str, value: f64 },
}

impl LinkFaults {
    pub fn validate(&self) -> Result<(), FaultsError> {
        for (field, value) in [
            ("loss_pct", self.loss_pct),
            ("duplicate_pct", self.duplicate_pct),
            ("reorder_pct", self.reorder_pct),
        ] {
            if !(value.is_finite() && (0.0..=100.0).contains(&value)) {
                return Err(FaultsError::Percentage { field, value });
            }
        }
        for (field, value) in [("cut_at_s", self.cut_at_s), ("cut_for_s", self.cut_for_s)] {
            if let Some(value) = value
                && !(value.is_finite() && value >= 0.0)
            {
                return Err(FaultsError::Seconds { field, value });
            }
        }
        Ok(())
    }

    /// Whether the link is cut at `now`.
    pub fn cut_active(&self, now: Duration) -> bool {
        let Some(at_s) = self.cut_at_s else {
            return false;
        };
        let t_s = now.as_secs_f64();
        t_s >= at_s && self.cut_for_s.is_none_or(|for_s| t_s < at_s + for_s)
    }
}

/// Which way a datagram travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ToDrone,
    ToController,
}

/// The seeded fault draws for both directions.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    faults: LinkFaults,
    to_drone: ChaCha8Rng,
    to_controller: ChaCha8Rng,
}

impl FaultInjector {
    pub fn new(faults: LinkFaults, seed: u64) -> Result<Self, FaultsError> {
        faults.validate()?;
        let mut to_drone = ChaCha8Rng::seed_from_u64(seed);
        to_drone.set_stream(1);
        let mut to_controller = ChaCha8Rng::seed_from_u64(seed);
        to_controller.set_stream(2);
        Ok(Self {
            faults,
            to_drone,
            to_controller,
        })
    }

    pub fn faults(&self) -> &LinkFaults {
        &self.faults
    }

    /// When copies of a datagram handed over at `now` arrive (empty: lost).
    pub fn route(&mut self, now: Duration, direction: Direction) -> Vec<Duration> {
        let f = self.faults;
        let rng = match direction {
            Direction::ToDrone => &mut self.to_drone,
            Direction::ToController => &mut self.to_controller,
        };
        // Draw all three every time so one fault never shifts another's.
        let loss = rng.random::<f64>() * 100.0 < f.loss_pct;
        let duplicate = rng.random::<f64>() * 100.0 < f.duplicate_pct;
        let reorder = rng.random::<f64>() * 100.0 < f.reorder_pct;
        if f.cut_active(now) || loss {
            return Vec::new();
        }
        let mut at = now + Duration::from_millis(f.delay_ms);
        if reorder {
            at += Duration::from_millis(f.reorder_extra_ms);
        }
        if duplicate { vec![at, at] } else { vec![at] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn no_faults_pass_everything_at_once() {
        let mut f = FaultInjector::new(LinkFaults::default(), 1).unwrap();
        for i in 0..1000u32 {
            assert_eq!(f.route(i * MS, Direction::ToDrone), vec![i * MS]);
        }
    }

    #[test]
    fn loss_rate_matches_and_is_reproducible() {
        let faults = LinkFaults {
            loss_pct: 20.0,
            ..LinkFaults::default()
        };
        let run = |seed| {
            let mut f = FaultInjector::new(faults, seed).unwrap();
            (0..20_000u32)
                .map(|i| f.route(i * MS, Direction::ToController).is_empty())
                .collect::<Vec<bool>>()
        };
        let lost = run(7).iter().filter(|&&l| l).count();
        // Binomial(20000, 0.2): sd ≈ 57, so 4000 ± 300 is > 5 sd.
        assert!((3700..4300).contains(&lost), "{lost}");
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn cut_delay_duplicate_reorder() {
        let faults = LinkFaults {
            delay_ms: 30,
            duplicate_pct: 100.0,
            reorder_pct: 100.0,
            reorder_extra_ms: 40,
            cut_at_s: Some(1.0),
            cut_for_s: Some(0.5),
            ..LinkFaults::default()
        };
        let mut f = FaultInjector::new(faults, 3).unwrap();
        assert_eq!(f.route(10 * MS, Direction::ToDrone), vec![80 * MS, 80 * MS]);
        assert!(f.route(1000 * MS, Direction::ToDrone).is_empty());
        assert!(f.route(1499 * MS, Direction::ToController).is_empty());
        assert_eq!(f.route(1500 * MS, Direction::ToDrone).len(), 2);
        let forever = LinkFaults {
            cut_at_s: Some(2.0),
            ..LinkFaults::default()
        };
        assert!(forever.cut_active(Duration::from_secs(1_000_000)));
        assert!(!forever.cut_active(1999 * MS));
    }

    #[test]
    fn bad_values_are_named() {
        let bad = LinkFaults {
            loss_pct: f64::NAN,
            ..LinkFaults::default()
        };
        assert!(matches!(
            FaultInjector::new(bad, 0),
            Err(FaultsError::Percentage {
                field: "loss_pct",
                ..
            })
        ));
        let bad = LinkFaults {
            cut_at_s: Some(-1.0),
            ..LinkFaults::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(FaultsError::Seconds {
                field: "cut_at_s",
                ..
            })
        ));
    }
}
