//! The loop's clock: real (monotonic, for the daemon), simulated (for
//! lockstep runs, tests and replay), or simulated and paced by the real one
//! (a lockstep flight watched live).
//!
//! Contract: tick `k` has the absolute deadline `k * 1e9 / 30` ns after the
//! clock's start ([`Tick::at_index`]), so waiting never accumulates drift.
//! `RealClock` is the only reader of a wall clock (`Instant`, monotonic) in
//! skyframe; everything below the runtime gets the tick's time instead.

use std::time::{Duration, Instant};

use skyframe_msgs::Tick;

/// How a wait for a deadline went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wake {
    /// How long after the deadline the wait returned, ns (0 when on time or
    /// simulated).
    pub late_ns: u64,
}

/// A source of tick deadlines.
pub trait Clock {
    /// Nanoseconds since the clock's start.
    fn now_ns(&self) -> u64;
    /// Blocks until `deadline_ns` after the start (returns at once when it
    /// has passed) and says how late it woke.
    fn wait_until(&mut self, deadline_ns: u64) -> Wake;
    /// Whether this clock follows real time (a simulated one never misses a
    /// deadline).
    fn is_real_time(&self) -> bool;

    /// Waits for the deadline of `tick`.
    fn wait_for(&mut self, tick: Tick) -> Wake {
        self.wait_until(tick.t_ns)
    }
}

/// Monotonic time since construction.
#[derive(Debug, Clone)]
pub struct RealClock {
    start: Instant,
    /// Sleep to this much before the deadline, then yield-spin the rest: the
    /// kernel's timer slack would otherwise add ~50–100 µs of jitter.
    spin_ns: u64,
}

impl RealClock {
    pub fn new() -> Self {
        Self::with_spin(Duration::from_micros(200))
    }

    /// A clock that spins for the last `spin` before each deadline.
    #[expect(
        clippy::disallowed_methods,
        reason = "the daemon's clock is the loop's one wall clock"
    )]
    pub fn with_spin(spin: Duration) -> Self {
        Self {
            start: Instant::now(),
            spin_ns: u64::try_from(spin.as_nanos()).unwrap_or(u64::MAX),
        }
    }
}

impl Default for RealClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for RealClock {
    fn now_ns(&self) -> u64 {
        // u64 ns cover 584 years of uptime.
        u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    fn wait_until(&mut self, deadline_ns: u64) -> Wake {
        loop {
            let now_ns = self.now_ns();
            if now_ns >= deadline_ns {
                return Wake {
                    late_ns: now_ns - deadline_ns,
                };
            }
            let remaining_ns = deadline_ns - now_ns;
            if remaining_ns > self.spin_ns {
                std::thread::sleep(Duration::from_nanos(remaining_ns - self.spin_ns));
            } else {
                std::thread::yield_now();
            }
        }
    }

    fn is_real_time(&self) -> bool {
        true
    }
}

/// Simulated time: a wait jumps straight to the deadline.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now_ns: u64,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns
    }

    fn wait_until(&mut self, deadline_ns: u64) -> Wake {
        self.now_ns = self.now_ns.max(deadline_ns);
        Wake { late_ns: 0 }
    }

    fn is_real_time(&self) -> bool {
        false
    }
}

/// Simulated time paced by the real clock: a wait blocks until the deadline
/// on the real clock, then the simulated time jumps to it. For a lockstep
/// flight a person watches live: the loop sees exactly the simulated clock
/// (no deadline misses, compute times of zero), so its outputs are
/// lockstep's.
#[derive(Debug, Clone, Default)]
pub struct PacedClock {
    sim: SimClock,
    real: RealClock,
}

impl PacedClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// The real clock the pace follows (the live view's frame times are on it).
    pub fn real(&self) -> &RealClock {
        &self.real
    }
}

impl Clock for PacedClock {
    fn now_ns(&self) -> u64 {
        self.sim.now_ns()
    }

    fn wait_until(&mut self, deadline_ns: u64) -> Wake {
        self.real.wait_until(deadline_ns);
        self.sim.wait_until(deadline_ns)
    }

    fn is_real_time(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_to_deadlines_and_never_goes_back() {
        let mut clock = SimClock::new();
        assert_eq!(clock.wait_for(Tick::at_index(3)).late_ns, 0);
        assert_eq!(clock.now_ns(), Tick::at_index(3).t_ns);
        clock.wait_until(5);
        assert_eq!(clock.now_ns(), Tick::at_index(3).t_ns);
    }

    #[test]
    fn a_paced_clock_shows_simulated_time_after_waiting_for_the_real_deadline() {
        let mut clock = PacedClock::new();
        let deadline_ns = 3_000_000;
        assert_eq!(clock.wait_until(deadline_ns).late_ns, 0);
        assert!(clock.real().now_ns() >= deadline_ns, "waited in real time");
        assert_eq!(clock.now_ns(), deadline_ns, "the loop sees the deadline");
        assert!(!clock.is_real_time(), "no deadline misses in lockstep");
    }

    #[test]
    fn real_clock_never_wakes_before_its_deadline() {
        let mut clock = RealClock::new();
        for k in 1..=3 {
            let deadline_ns = k * 2_000_000;
            clock.wait_until(deadline_ns);
            assert!(clock.now_ns() >= deadline_ns);
        }
        assert!(clock.is_real_time());
    }
}
