//! Bebop-like flight dynamics: the response of the airframe to PCMD.
//!
//! Contract (the control engineer identifies an MPC model from exactly this;
//! `docs/sim.md` lists the same equations and defaults):
//! - Per horizontal axis of the yaw frame, the tilt follows the commanded tilt
//!   `pct/100 · max_tilt` through a first-order lag `tau_tilt_s`; the
//!   acceleration is `g·tan(tilt) − k_drag·v` (+ an optional world-frame gust
//!   acceleration). Roll + moves right (body −y, body x forward, z up),
//!   pitch + moves forward. With `flag == 0` the drone's own autopilot holds
//!   the spot where the hover began (the Bebop's downward optical flow): the
//!   commanded tilt per axis is `atan((−k_p·Δx − k_v·v)/g)`, clamped to
//!   `max_tilt`, with Δx the drift from that spot, so a dropped link or a
//!   hover command brakes the drone instead of letting it coast, and a
//!   steady gust `a` leaves an offset of `a/k_p`. It holds its spot the
//!   same way through take-off and landing (the firmware's manoeuvres,
//!   PCMD ignored).
//! - The vertical speed follows `gaz_pct/100 · max_vertical_speed` through the
//!   lag `tau_z_s`; the yaw rate follows `−yaw_pct/100 · max_rotation_speed`
//!   through `tau_yaw_s` (PCMD yaw + is clockwise seen from above, the world
//!   yaw + is counter-clockwise).
//! - Take-off climbs to `takeoff_altitude_m` in `takeoff_duration_s` along a
//!   smooth-step height profile (TakingOff → Hovering), landing
//!   descends at `landing_speed_m_s`, an emergency cuts the motors (free fall
//!   against drag). The battery drains at `battery_drain_pct_per_s` while the
//!   motors run; at 0 % the drone lands by itself.
//! - Integration uses a fixed internal step `step_ns` on an absolute time grid
//!   with exact discretisation of the lags, so results do not depend on how
//!   often the caller advances time, and are bit-identical run to run.

use skyframe_msgs::link::{FlyingState, PilotCommand, Telemetry};

use skyframe_mission::airframe::{DynamicsError, DynamicsParams, wrap_angle};

/// The true state of the simulated airframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneState {
    /// World frame, z up, m.
    pub position_m: [f64; 3],
    /// World frame, m/s.
    pub velocity_m_s: [f64; 3],
    /// Heading of body x, + from world x towards world y, radians (unwrapped).
    pub yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
    /// Tilt towards body x (nose down, moves forward), radians.
    pub tilt_forward_rad: f64,
    /// Tilt towards body −y (right wing down, moves right), radians.
    pub tilt_right_rad: f64,
    pub flying_state: FlyingState,
    pub battery_pct: f64,
}

/// The airframe, its current pilot command and disturbances.
#[derive(Debug, Clone)]
pub struct Dynamics {
    params: DynamicsParams,
    state: DroneState,
    command: PilotCommand,
    gust_world_m_s2: [f64; 2],
    /// Time since the take-off began (the climb follows a fixed profile).
    takeoff_elapsed_s: f64,
    /// Where the firmware's hover hold began (x, y), while it holds.
    hover_anchor_m: Option<[f64; 2]>,
}

impl Dynamics {
    /// A landed drone at `position_m` (its z is put on the floor) facing `yaw_rad`.
    pub fn new(
        params: DynamicsParams,
        position_m: [f64; 2],
        yaw_rad: f64,
    ) -> Result<Self, DynamicsError> {
        params.validate()?;
        for (field, value) in [
            ("start.x", position_m[0]),
            ("start.y", position_m[1]),
            ("start.yaw", yaw_rad),
        ] {
            if !value.is_finite() {
                return Err(DynamicsError::Invalid {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        Ok(Self {
            params,
            state: DroneState {
                position_m: [position_m[0], position_m[1], 0.0],
                velocity_m_s: [0.0; 3],
                yaw_rad,
                yaw_rate_rad_s: 0.0,
                tilt_forward_rad: 0.0,
                tilt_right_rad: 0.0,
                flying_state: FlyingState::Landed,
                battery_pct: 100.0,
            },
            command: PilotCommand::HOVER,
            gust_world_m_s2: [0.0; 2],
            takeoff_elapsed_s: 0.0,
            hover_anchor_m: None,
        })
    }

    pub fn params(&self) -> &DynamicsParams {
        &self.params
    }

    pub fn state(&self) -> &DroneState {
        &self.state
    }

    /// A constant horizontal disturbance acceleration in the world frame (fault injection).
    pub fn set_gust(&mut self, gust_world_m_s2: [f64; 2]) {
        self.gust_world_m_s2 = gust_world_m_s2.map(|g| if g.is_finite() { g } else { 0.0 });
    }

    /// The pilot command held until the next one.
    pub fn set_pilot(&mut self, command: PilotCommand) {
        self.command = command;
    }

    pub fn take_off(&mut self) {
        if self.state.flying_state == FlyingState::Landed && self.state.battery_pct > 0.0 {
            self.state.flying_state = FlyingState::TakingOff;
            self.takeoff_elapsed_s = 0.0;
        }
    }

    pub fn land(&mut self) {
        if matches!(
            self.state.flying_state,
            FlyingState::TakingOff | FlyingState::Hovering | FlyingState::Flying
        ) {
            self.state.flying_state = FlyingState::Landing;
        }
    }

    pub fn emergency(&mut self) {
        if self.state.flying_state != FlyingState::Landed {
            self.state.flying_state = FlyingState::Emergency;
        }
    }

    /// Advance by one internal step.
    pub fn step(&mut self) {
        let p = self.params;
        let dt = p.step_ns as f64 * 1e-9;
        let s = &mut self.state;
        let airborne = !matches!(s.flying_state, FlyingState::Landed);
        if !airborne {
            s.velocity_m_s = [0.0; 3];
            s.yaw_rate_rad_s = 0.0;
            s.tilt_forward_rad = 0.0;
            s.tilt_right_rad = 0.0;
            return;
        }
        let max_tilt = p.max_tilt_deg.to_radians();
        let piloted = matches!(s.flying_state, FlyingState::Hovering | FlyingState::Flying);
        let cmd = self.command;
        // Take-off and landing are the firmware's own manoeuvres: it holds
        // its spot through them as in a hover, whatever the PCMD says.
        let holding = matches!(
            s.flying_state,
            FlyingState::TakingOff | FlyingState::Landing
        ) || (piloted && cmd.flag == 0);
        let pct = |v: i8| f64::from(v.clamp(-100, 100)) / 100.0;
        let (tilt_fwd_cmd, tilt_right_cmd) = if piloted && cmd.flag != 0 {
            (pct(cmd.pitch_pct) * max_tilt, pct(cmd.roll_pct) * max_tilt)
        } else if holding {
            let anchor = *self
                .hover_anchor_m
                .get_or_insert([s.position_m[0], s.position_m[1]]);
            let drift = [s.position_m[0] - anchor[0], s.position_m[1] - anchor[1]];
            p.hover_hold_tilt_rad(s.yaw_rad, s.velocity_m_s, drift)
        } else {
            (0.0, 0.0)
        };
        if !holding {
            self.hover_anchor_m = None;
        }
        let yaw_rate_cmd = if piloted {
            -pct(cmd.yaw_pct) * p.max_rotation_speed_deg_s.to_radians()
        } else {
            0.0
        };
        let vz_cmd = match s.flying_state {
            FlyingState::Landing => -p.landing_speed_m_s,
            _ => pct(cmd.gaz_pct) * p.max_vertical_speed_m_s,
        };
        let lag = |tau: f64| 1.0 - (-dt / tau).exp();
        s.tilt_forward_rad += (tilt_fwd_cmd - s.tilt_forward_rad) * lag(p.tau_tilt_s);
        s.tilt_right_rad += (tilt_right_cmd - s.tilt_right_rad) * lag(p.tau_tilt_s);
        s.yaw_rate_rad_s += (yaw_rate_cmd - s.yaw_rate_rad_s) * lag(p.tau_yaw_s);

        let (sy, cy) = s.yaw_rad.sin_cos();
        let emergency = s.flying_state == FlyingState::Emergency;
        let (ax, ay, az);
        if emergency {
            ax = -p.k_drag_per_s * s.velocity_m_s[0];
            ay = -p.k_drag_per_s * s.velocity_m_s[1];
            az = -p.gravity_m_s2 - p.k_drag_per_s * s.velocity_m_s[2];
        } else {
            let a_fwd = p.gravity_m_s2 * s.tilt_forward_rad.tan();
            let a_left = -p.gravity_m_s2 * s.tilt_right_rad.tan();
            ax = cy * a_fwd - sy * a_left - p.k_drag_per_s * s.velocity_m_s[0]
                + self.gust_world_m_s2[0];
            ay = sy * a_fwd + cy * a_left - p.k_drag_per_s * s.velocity_m_s[1]
                + self.gust_world_m_s2[1];
            az = 0.0;
        }
        // Semi-implicit Euler: velocity first, then position with the new velocity.
        s.velocity_m_s[0] += ax * dt;
        s.velocity_m_s[1] += ay * dt;
        if s.flying_state == FlyingState::TakingOff {
            // The firmware's climb: z = h·(3σ² − 2σ³), σ = elapsed / duration.
            self.takeoff_elapsed_s += dt;
            let sigma = (self.takeoff_elapsed_s / p.takeoff_duration_s).min(1.0);
            let z_next = p.takeoff_altitude_m * sigma * sigma * (3.0 - 2.0 * sigma);
            s.velocity_m_s[2] = (z_next - s.position_m[2]) / dt;
        } else if emergency {
            s.velocity_m_s[2] += az * dt;
        } else {
            s.velocity_m_s[2] += (vz_cmd - s.velocity_m_s[2]) * lag(p.tau_z_s);
        }
        for axis in 0..3 {
            s.position_m[axis] += s.velocity_m_s[axis] * dt;
        }
        s.yaw_rad += s.yaw_rate_rad_s * dt;
        s.battery_pct = (s.battery_pct - p.battery_drain_pct_per_s * dt).max(0.0);

        if s.position_m[2] <= 0.0 {
            // The floor: a landing or a fall ends here; flight commanded downwards stops.
            s.position_m[2] = 0.0;
            if matches!(
                s.flying_state,
                FlyingState::Landing | FlyingState::Emergency
            ) {
                s.flying_state = FlyingState::Landed;
                s.velocity_m_s = [0.0; 3];
                s.yaw_rate_rad_s = 0.0;
            } else {
                s.velocity_m_s[2] = s.velocity_m_s[2].max(0.0);
            }
        }
        match s.flying_state {
            FlyingState::TakingOff if self.takeoff_elapsed_s >= p.takeoff_duration_s => {
                s.flying_state = FlyingState::Hovering;
                s.velocity_m_s[2] = 0.0;
            }
            FlyingState::Hovering | FlyingState::Flying => {
                if s.battery_pct <= 0.0 {
                    s.flying_state = FlyingState::Landing;
                } else {
                    let active = (cmd.flag != 0 && (cmd.roll_pct != 0 || cmd.pitch_pct != 0))
                        || cmd.yaw_pct != 0
                        || cmd.gaz_pct != 0;
                    s.flying_state = if active {
                        FlyingState::Flying
                    } else {
                        FlyingState::Hovering
                    };
                }
            }
            _ => {}
        }
    }

    /// A telemetry sample of the current state (see `Telemetry` for the conventions).
    pub fn telemetry(&self, t_ns: u64) -> Telemetry {
        let s = &self.state;
        Telemetry {
            flying_state: s.flying_state,
            roll_rad: s.tilt_right_rad as f32,
            // Telemetry pitch is + nose up; a forward tilt is nose down.
            pitch_rad: -s.tilt_forward_rad as f32,
            yaw_rad: wrap_angle(s.yaw_rad) as f32,
            velocity_world_m_s: s.velocity_m_s.map(|v| v as f32),
            altitude_m: s.position_m[2] as f32,
            // The camera is the drone's (`SimDrone`), not the airframe's.
            camera_tilt_deg: 0.0,
            battery_pct: s.battery_pct.ceil().clamp(0.0, 100.0) as u8,
            ..Telemetry::measured_at(t_ns)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn airborne() -> Dynamics {
        let mut d = Dynamics::new(DynamicsParams::default(), [0.0, 0.0], 0.0).unwrap();
        d.take_off();
        for _ in 0..5000 {
            d.step();
        }
        assert_eq!(d.state().flying_state, FlyingState::Hovering);
        d
    }

    fn run_s(d: &mut Dynamics, seconds: f64) {
        let steps = (seconds * 1e9 / d.params().step_ns as f64).round() as usize;
        for _ in 0..steps {
            d.step();
        }
    }

    #[test]
    fn take_off_reaches_one_metre_in_about_two_seconds() {
        let mut d = Dynamics::new(DynamicsParams::default(), [0.0, 0.0], 0.0).unwrap();
        d.take_off();
        let mut t_hover_s = None;
        for i in 0..5000 {
            d.step();
            if t_hover_s.is_none() && d.state().flying_state == FlyingState::Hovering {
                t_hover_s = Some((i + 1) as f64 * 1e-3);
            }
        }
        let t = t_hover_s.unwrap();
        assert!((t - 2.0).abs() < 0.01, "take-off took {t} s");
        assert!((d.state().position_m[2] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn full_pitch_reaches_the_terminal_speed() {
        let mut d = airborne();
        d.set_pilot(PilotCommand {
            pitch_pct: 100,
            flag: 1,
            ..PilotCommand::HOVER
        });
        run_s(&mut d, 15.0);
        let expected = 9.81 * 15f64.to_radians().tan() / 0.6;
        let v = d.state().velocity_m_s;
        assert!(
            (v[0] - expected).abs() < 0.01 * expected,
            "{v:?} vs {expected}"
        );
        assert!(v[1].abs() < 1e-9);
        assert!((d.state().tilt_forward_rad - 15f64.to_radians()).abs() < 1e-6);
        assert_eq!(d.state().flying_state, FlyingState::Flying);
    }

    #[test]
    fn roll_right_moves_towards_body_minus_y() {
        let mut d = airborne();
        // Facing world +y, body right is world +x.
        d.state.yaw_rad = std::f64::consts::FRAC_PI_2;
        d.set_pilot(PilotCommand {
            roll_pct: 50,
            flag: 1,
            ..PilotCommand::HOVER
        });
        run_s(&mut d, 2.0);
        let v = d.state().velocity_m_s;
        assert!(v[0] > 0.5 && v[1].abs() < 1e-6, "{v:?}");
        let t = d.telemetry(0);
        assert!(t.roll_rad > 0.0);
    }

    #[test]
    fn flag_zero_ignores_roll_and_pitch() {
        let mut d = airborne();
        d.set_pilot(PilotCommand {
            pitch_pct: 100,
            roll_pct: 100,
            flag: 0,
            ..PilotCommand::HOVER
        });
        run_s(&mut d, 2.0);
        assert_eq!(d.state().velocity_m_s[0], 0.0);
        assert_eq!(d.state().flying_state, FlyingState::Hovering);
    }

    #[test]
    fn flag_zero_brakes_a_moving_drone_instead_of_coasting() {
        let mut d = airborne();
        d.state.yaw_rad = 0.7;
        d.state.velocity_m_s = [1.0, -0.5, 0.0];
        let start = d.state().position_m;
        d.set_pilot(PilotCommand::HOVER);
        run_s(&mut d, 3.0);
        let v = d.state().velocity_m_s;
        let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        assert!(speed < 0.05, "{v:?}");
        let p = d.state().position_m;
        let travelled = ((p[0] - start[0]).powi(2) + (p[1] - start[1]).powi(2)).sqrt();
        // Drag alone would coast |v|/k_drag = 1.86 m; the hold stops it
        // within a few tenths and pulls it back towards where it began.
        assert!(travelled < 0.4, "travelled {travelled} m");
    }

    #[test]
    fn a_steady_gust_under_hover_leaves_the_documented_offset() {
        let mut d = airborne();
        d.set_pilot(PilotCommand::HOVER);
        run_s(&mut d, 1.0);
        let start = d.state().position_m;
        d.set_gust([0.8, 0.0]);
        run_s(&mut d, 20.0);
        let offset = d.state().position_m[0] - start[0];
        // At rest the hold's restoring term balances the gust: a / k_p.
        let expected = 0.8 / DynamicsParams::default().hover_stiffness_per_s2;
        assert!(
            (offset - expected).abs() < 0.02 * expected,
            "{offset} vs {expected}"
        );
    }

    #[test]
    fn vertical_speed_and_yaw_rate_respect_their_maxima() {
        let mut d = airborne();
        d.set_pilot(PilotCommand {
            gaz_pct: 100,
            yaw_pct: 100,
            ..PilotCommand::HOVER
        });
        let mut max_vz: f64 = 0.0;
        let mut max_rate: f64 = 0.0;
        for _ in 0..3000 {
            d.step();
            max_vz = max_vz.max(d.state().velocity_m_s[2]);
            max_rate = max_rate.max(d.state().yaw_rate_rad_s.abs());
        }
        assert!(max_vz <= 1.0 + 1e-12 && max_vz > 0.99, "{max_vz}");
        assert!(max_rate <= 100f64.to_radians() + 1e-12 && max_rate > 0.99 * 100f64.to_radians());
        // PCMD yaw + is clockwise from above: the world yaw decreases.
        assert!(d.state().yaw_rate_rad_s < 0.0);
        // Climbed about 3 s × 1 m/s minus the lag (0.3 s × 1 m/s).
        let z = d.state().position_m[2];
        assert!((z - (1.0 + 3.0 - 0.3)).abs() < 0.05, "{z}");
    }

    #[test]
    fn landing_descends_at_half_a_metre_per_second_and_emergency_falls() {
        let mut d = airborne();
        d.land();
        run_s(&mut d, 1.5);
        assert!((d.state().velocity_m_s[2] + 0.5).abs() < 0.01);
        run_s(&mut d, 2.0);
        assert_eq!(d.state().flying_state, FlyingState::Landed);
        assert_eq!(d.state().position_m[2], 0.0);

        let mut e = airborne();
        e.emergency();
        run_s(&mut e, 0.2);
        assert!(e.state().velocity_m_s[2] < -1.5);
        run_s(&mut e, 2.0);
        assert_eq!(e.state().flying_state, FlyingState::Landed);
    }

    #[test]
    fn battery_drains_only_in_flight() {
        let mut d = Dynamics::new(DynamicsParams::default(), [0.0, 0.0], 0.0).unwrap();
        run_s(&mut d, 10.0);
        assert_eq!(d.state().battery_pct, 100.0);
        let mut d = airborne();
        let before = d.state().battery_pct;
        run_s(&mut d, 60.0);
        assert!((before - d.state().battery_pct - 4.0).abs() < 1e-6);
    }

    #[test]
    fn bad_parameters_are_rejected_by_name() {
        let params = DynamicsParams {
            tau_tilt_s: f64::NAN,
            ..Default::default()
        };
        let err = Dynamics::new(params, [0.0, 0.0], 0.0).unwrap_err();
        assert!(err.to_string().contains("tau_tilt_s"));
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0, std::f64::consts::PI] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            assert!(((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9);
        }
    }
}
