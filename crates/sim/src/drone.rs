//! `SimDrone`: the simulated Bebop 2 behind the same `DroneLink` trait as the real one.
//!
//! Contract: lockstep. `send` and `poll` first advance the world to the tick's
//! time on an absolute grid of `DynamicsParams::step_ns` steps, so the result
//! never depends on how often they are called. On that grid, every 200 ms a
//! telemetry sample is taken with the scene's telemetry errors (the newest one
//! is returned by the next poll), and
//! at every 30 Hz frame time (`index · 10⁹ / 30` ns) the detector model and the
//! marker pose are sampled from the seeded RNGs (one stream each), whether or
//! not anyone collects them. Rendering is lazy: a frame is rendered only when
//! frame output is switched on (then once per poll, for the newest frame) or
//! for a photo. Time going backwards is an error.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_msgs::link::{
    CameraFrame, DeferredFrame, DroneCommand, DroneLink, LinkInputs, Telemetry,
};
use skyframe_msgs::{Detections, Tick};

use crate::camera::{CameraPose, Intrinsics};
use crate::dynamics::{DroneState, Dynamics};
use crate::render::render;
use crate::scene::Scene;
use crate::sensors::{detect, marker_pose, project_people};
use crate::telemetry::TelemetryErrorModel;
use skyframe_mission::airframe::{DynamicsError, DynamicsParams};
use skyframe_mission::observer::PoseSample;

/// Telemetry period of the Bebop 2 firmware (5 Hz).
pub const TELEMETRY_PERIOD_NS: u64 = 200_000_000;
/// Camera frame rate.
pub const FRAME_RATE_HZ: u64 = 30;
/// Virtual camera tilt limits of the Bebop 2, degrees.
pub const TILT_LIMITS_DEG: (f64, f64) = (-83.0, 17.0);

/// Errors of the simulated link.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("tick time went backwards: {tick_ns} ns is before the simulation time {sim_ns} ns")]
    TimeWentBackwards { tick_ns: u64, sim_ns: u64 },
    #[error("camera tilt {tilt_deg} is not finite")]
    NonFiniteTilt { tilt_deg: f32 },
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    #[error("telemetry errors: {0}")]
    TelemetryErrors(#[from] crate::telemetry::TelemetryErrorsError),
}

/// The simulated drone in its scene.
#[derive(Debug, Clone)]
pub struct SimDrone {
    scene: Scene,
    intrinsics: Intrinsics,
    dynamics: Dynamics,
    detector_rng: ChaCha8Rng,
    pose_rng: ChaCha8Rng,
    telemetry_errors: TelemetryErrorModel,
    /// Simulation time: a whole number of internal steps.
    t_ns: u64,
    camera_tilt_rad: f64,
    frame_output: bool,
    next_telemetry_ns: u64,
    next_frame_index: u64,
    telemetry: Option<Telemetry>,
    detections: Option<Detections>,
    /// The newest marker pose and the true position it measured.
    pose: Option<(PoseSample, [f64; 3])>,
    new_frame: Option<u64>,
    photo: Option<CameraFrame>,
    /// Frames are left for `take_deferred_frame` instead of rendered in `poll`.
    defer_rendering: bool,
    /// The camera pose, the render time and the frame time of the frame
    /// left unrendered.
    deferred: Option<(CameraPose, u64, u64)>,
    /// The camera pose and time of the photo left unrendered.
    deferred_photo: Option<(CameraPose, u64)>,
}

impl SimDrone {
    /// A landed drone at the scene's take-off spot. `seed` seeds the sensor
    /// noise and the telemetry errors.
    pub fn new(scene: Scene, params: DynamicsParams, seed: u64) -> Result<Self, SimError> {
        let telemetry_errors = TelemetryErrorModel::new(scene.noise.telemetry_errors(), seed)?;
        let dynamics = Dynamics::new(
            params,
            scene.takeoff.position_m,
            scene.takeoff.yaw_deg.to_radians(),
        )?;
        // Independent streams so that pose noise never shifts detector noise.
        let mut detector_rng = ChaCha8Rng::seed_from_u64(seed);
        detector_rng.set_stream(1);
        let mut pose_rng = ChaCha8Rng::seed_from_u64(seed);
        pose_rng.set_stream(2);
        Ok(Self {
            scene,
            intrinsics: Intrinsics::BEBOP2,
            dynamics,
            detector_rng,
            pose_rng,
            telemetry_errors,
            t_ns: 0,
            camera_tilt_rad: 0.0,
            frame_output: false,
            next_telemetry_ns: 0,
            next_frame_index: 0,
            telemetry: None,
            detections: None,
            pose: None,
            new_frame: None,
            photo: None,
            defer_rendering: false,
            deferred: None,
            deferred_photo: None,
        })
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The true state (for scoring and plots; the flight code uses the sensors).
    pub fn truth(&self) -> &DroneState {
        self.dynamics.state()
    }

    /// Simulation time, ns.
    pub fn t_ns(&self) -> u64 {
        self.t_ns
    }

    /// Switch rendered camera frames in `poll` on or off (off by default).
    pub fn set_frame_output(&mut self, on: bool) {
        self.frame_output = on;
    }

    /// With `on`, a frame due while the camera is on is not rendered in
    /// `poll` but left for [`DroneLink::take_deferred_frame`] (the emulator
    /// renders it on its video thread), and a photo is not rendered in
    /// `send` but left for [`SimDrone::take_deferred_photo`] (a photo
    /// rendered inside the daemon's tick cost it 50 ms). Off by default.
    pub fn set_deferred_rendering(&mut self, on: bool) {
        self.defer_rendering = on;
    }

    /// A constant world-frame gust acceleration (fault injection).
    pub fn set_gust(&mut self, gust_world_m_s2: [f64; 2]) {
        self.dynamics.set_gust(gust_world_m_s2);
    }

    /// The true camera pose now.
    pub fn camera_pose(&self) -> CameraPose {
        let s = self.dynamics.state();
        CameraPose {
            position_world_m: s.position_m,
            yaw_rad: s.yaw_rad,
            tilt_rad: self.camera_tilt_rad,
        }
    }

    /// A job rendering the view from `pose` at `render_t_ns`, stamped
    /// `frame_t_ns`.
    fn render_job(&self, pose: CameraPose, render_t_ns: u64, frame_t_ns: u64) -> DeferredFrame {
        let (scene, intrinsics) = (self.scene.clone(), self.intrinsics);
        Box::new(move || {
            let mut frame = render(&scene, &pose, &intrinsics, render_t_ns);
            frame.t_ns = frame_t_ns;
            frame
        })
    }

    /// The newest photo left unrendered (deferred rendering), to render
    /// where the caller likes: the very picture `send` would have rendered.
    pub fn take_deferred_photo(&mut self) -> Option<DeferredFrame> {
        let (pose, t_ns) = self.deferred_photo.take()?;
        Some(self.render_job(pose, t_ns, t_ns))
    }

    /// The newest frame's detections since the last call (the perception stand-in).
    pub fn take_detections(&mut self) -> Option<Detections> {
        self.detections.take()
    }

    /// The newest marker-based pose since the last call.
    pub fn take_pose(&mut self) -> Option<PoseSample> {
        self.take_pose_and_truth().map(|(pose, _)| pose)
    }

    /// The newest marker pose, as [`Self::take_pose`], with the true camera
    /// position at its capture time (for the pose's honesty).
    pub fn take_pose_and_truth(&mut self) -> Option<(PoseSample, [f64; 3])> {
        self.pose.take()
    }

    /// Renders the current view (costly; see the module contract).
    pub fn render_now(&self) -> CameraFrame {
        render(
            &self.scene,
            &self.camera_pose(),
            &self.intrinsics,
            self.t_ns,
        )
    }

    fn frame_time_ns(index: u64) -> u64 {
        index * 1_000_000_000 / FRAME_RATE_HZ
    }

    /// Advance the world to `t_ns` (to the last internal step at or before it).
    fn advance_to(&mut self, t_ns: u64) -> Result<(), SimError> {
        let step_ns = self.dynamics.params().step_ns;
        if t_ns + step_ns <= self.t_ns {
            return Err(SimError::TimeWentBackwards {
                tick_ns: t_ns,
                sim_ns: self.t_ns,
            });
        }
        loop {
            // Samples due at the current time come first, so t = 0 has them too.
            while self.next_telemetry_ns <= self.t_ns {
                let truth = Telemetry {
                    camera_tilt_deg: self.camera_tilt_rad.to_degrees() as f32,
                    ..self.dynamics.telemetry(self.next_telemetry_ns)
                };
                self.telemetry = Some(self.telemetry_errors.apply(&truth));
                self.next_telemetry_ns += TELEMETRY_PERIOD_NS;
            }
            while Self::frame_time_ns(self.next_frame_index) <= self.t_ns {
                self.sample_frame(Self::frame_time_ns(self.next_frame_index));
                self.next_frame_index += 1;
            }
            if self.t_ns + step_ns > t_ns {
                return Ok(());
            }
            self.dynamics.step();
            self.t_ns += step_ns;
        }
    }

    fn sample_frame(&mut self, frame_t_ns: u64) {
        let pose = self.camera_pose();
        let views = project_people(&self.scene.people, &pose, &self.intrinsics);
        self.detections = Some(detect(
            &views,
            &self.intrinsics,
            &self.scene.detector,
            &self.scene.noise,
            &mut self.detector_rng,
            frame_t_ns,
        ));
        self.pose = Some((
            marker_pose(
                pose.position_world_m,
                pose.yaw_rad,
                &self.scene.noise,
                &mut self.pose_rng,
                frame_t_ns,
            ),
            pose.position_world_m,
        ));
        self.new_frame = Some(frame_t_ns);
    }
}

impl DroneLink for SimDrone {
    type Error = SimError;

    fn send(&mut self, tick: Tick, command: DroneCommand) -> Result<(), SimError> {
        self.advance_to(tick.t_ns)?;
        match command {
            DroneCommand::TakeOff => self.dynamics.take_off(),
            DroneCommand::Land => self.dynamics.land(),
            DroneCommand::Emergency => self.dynamics.emergency(),
            DroneCommand::Pilot(pilot) => self.dynamics.set_pilot(pilot),
            DroneCommand::CameraTilt { tilt_deg } => {
                if !tilt_deg.is_finite() {
                    return Err(SimError::NonFiniteTilt { tilt_deg });
                }
                let (lo, hi) = TILT_LIMITS_DEG;
                self.camera_tilt_rad = f64::from(tilt_deg).clamp(lo, hi).to_radians();
            }
            DroneCommand::TakePhoto if self.defer_rendering => {
                self.deferred_photo = Some((self.camera_pose(), self.t_ns));
            }
            DroneCommand::TakePhoto => self.photo = Some(self.render_now()),
        }
        Ok(())
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, SimError> {
        self.advance_to(tick.t_ns)?;
        let frame = match self.new_frame.take() {
            Some(frame_t_ns) if self.frame_output && self.defer_rendering => {
                self.deferred = Some((self.camera_pose(), self.t_ns, frame_t_ns));
                None
            }
            Some(frame_t_ns) if self.frame_output => {
                let mut frame = self.render_now();
                frame.t_ns = frame_t_ns;
                Some(frame)
            }
            _ => None,
        };
        Ok(LinkInputs {
            telemetry: self.telemetry.take(),
            frame,
            photo: self.photo.take(),
        })
    }

    fn take_deferred_frame(&mut self) -> Option<DeferredFrame> {
        let (pose, render_t_ns, frame_t_ns) = self.deferred.take()?;
        // The same picture `poll` would have rendered at the same moment.
        Some(self.render_job(pose, render_t_ns, frame_t_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyframe_msgs::link::{FlyingState, PilotCommand};

    fn drone() -> SimDrone {
        SimDrone::new(
            Scene::builtin("three-people").unwrap(),
            DynamicsParams::default(),
            4,
        )
        .unwrap()
    }

    fn fly(d: &mut SimDrone, ticks: std::ops::Range<u64>, every: u64) -> Vec<LinkInputs> {
        ticks
            .filter(|i| i % every == 0)
            .map(|i| d.poll(Tick::at_index(i)).unwrap())
            .collect()
    }

    #[test]
    fn telemetry_comes_at_five_hertz() {
        let mut d = drone();
        d.send(Tick::at_index(0), DroneCommand::TakeOff).unwrap();
        let inputs = fly(&mut d, 0..300, 1);
        let times: Vec<u64> = inputs
            .iter()
            .filter_map(|i| i.telemetry.map(|t| t.t_ns))
            .collect();
        assert_eq!(times.len(), 50);
        assert!(times.windows(2).all(|w| w[1] - w[0] == TELEMETRY_PERIOD_NS));
        assert!(
            inputs.iter().all(|i| i.frame.is_none()),
            "frames are off by default"
        );
        assert_eq!(d.truth().flying_state, FlyingState::Hovering);
    }

    /// The scene's telemetry errors reach every sample (a flying drone's
    /// velocity is never the truth), whatever the poll schedule; with the
    /// noise off each sample is the airframe's truth.
    #[test]
    fn telemetry_carries_the_scene_s_errors_and_none_with_the_noise_off() {
        let take_off_and_collect = |d: &mut SimDrone, every: u64| {
            d.send(Tick::at_index(0), DroneCommand::TakeOff).unwrap();
            (0..300)
                .filter(|i| i % every == 0)
                .filter_map(|i| d.poll(Tick::at_index(i)).unwrap().telemetry)
                .collect::<Vec<_>>()
        };
        let every_tick = take_off_and_collect(&mut drone(), 1);
        let every_fifth = take_off_and_collect(&mut drone(), 5);
        assert_eq!(every_tick.len(), 50);
        // Polled every fifth tick (6 Hz), some samples are overwritten by
        // the next before a poll: those that arrive are the same samples.
        assert!(every_fifth.iter().all(|t| every_tick.contains(t)));
        let flying: Vec<_> = every_tick
            .iter()
            .filter(|t| t.flying_state != FlyingState::Landed)
            .collect();
        assert!(flying.len() > 40);

        let mut scene = Scene::builtin("three-people").unwrap();
        scene.noise = crate::scene::NoiseConfig::off();
        let mut exact = SimDrone::new(scene, DynamicsParams::default(), 4).unwrap();
        let exact_samples = take_off_and_collect(&mut exact, 1);
        let mut differing = 0;
        for (noisy, exact) in every_tick.iter().zip(&exact_samples) {
            assert_eq!(noisy.t_ns, exact.t_ns);
            if noisy.flying_state != FlyingState::Landed {
                differing += usize::from(noisy.velocity_world_m_s != exact.velocity_world_m_s);
            }
            assert_ne!(noisy.yaw_rad, exact.yaw_rad, "the attitude has noise");
        }
        assert_eq!(differing, flying.len(), "every flying velocity has errors");
    }

    /// A deferred frame is the very picture `poll` renders, with its time,
    /// and comes once; `poll` itself then carries none.
    #[test]
    fn a_deferred_frame_is_the_frame_poll_would_render() {
        let frames = |deferred: bool| {
            let mut d = drone();
            d.set_frame_output(true);
            d.set_deferred_rendering(deferred);
            d.send(Tick::at_index(0), DroneCommand::TakeOff).unwrap();
            let mut frames = Vec::new();
            for index in 1..40 {
                let inputs = d.poll(Tick::at_index(index)).unwrap();
                let later = d.take_deferred_frame();
                assert!(d.take_deferred_frame().is_none(), "once");
                if deferred {
                    assert!(inputs.frame.is_none());
                    frames.extend(later.map(|render| render()));
                } else {
                    assert!(later.is_none());
                    frames.extend(inputs.frame);
                }
            }
            frames
        };
        let inline = frames(false);
        assert!(inline.len() >= 10, "{} frames", inline.len());
        assert_eq!(frames(true), inline);
    }

    #[test]
    fn the_result_does_not_depend_on_the_poll_rate() {
        let run = |every: u64| {
            let mut d = drone();
            d.send(Tick::at_index(0), DroneCommand::TakeOff).unwrap();
            fly(&mut d, 1..90, every);
            d.send(
                Tick::at_index(90),
                DroneCommand::Pilot(PilotCommand {
                    pitch_pct: 40,
                    roll_pct: -20,
                    yaw_pct: 10,
                    gaz_pct: 30,
                    flag: 1,
                }),
            )
            .unwrap();
            fly(&mut d, 91..200, every);
            d.poll(Tick::at_index(200)).unwrap();
            (*d.truth(), d.take_detections(), d.take_pose())
        };
        let a = run(1);
        assert_eq!(a, run(3));
        assert_eq!(a, run(7));
        assert!(a.1.is_some() && a.2.is_some());
    }

    #[test]
    fn frames_and_photos_render_on_request() {
        let mut d = drone();
        d.set_frame_output(true);
        let first = d.poll(Tick::at_index(0)).unwrap();
        let frame = first.frame.unwrap();
        assert_eq!(
            (frame.width_px, frame.height_px, frame.bgr.len()),
            (856, 480, 856 * 480 * 3)
        );
        d.send(Tick::at_index(1), DroneCommand::TakePhoto).unwrap();
        let second = d.poll(Tick::at_index(1)).unwrap();
        let photo = second.photo.unwrap();
        assert!(d.poll(Tick::at_index(2)).unwrap().photo.is_none());
        assert!(d.take_deferred_photo().is_none());
        // Deferred, the photo is left for the caller: the same picture.
        let mut deferred = drone();
        deferred.set_deferred_rendering(true);
        deferred.poll(Tick::at_index(0)).unwrap();
        deferred
            .send(Tick::at_index(1), DroneCommand::TakePhoto)
            .unwrap();
        assert!(deferred.poll(Tick::at_index(1)).unwrap().photo.is_none());
        let render = deferred.take_deferred_photo().unwrap();
        assert_eq!(render(), photo);
        assert!(deferred.take_deferred_photo().is_none());
    }

    #[test]
    fn time_going_backwards_is_an_error() {
        let mut d = drone();
        d.poll(Tick::at_index(10)).unwrap();
        assert!(matches!(
            d.poll(Tick::at_index(2)),
            Err(SimError::TimeWentBackwards { .. })
        ));
        assert!(matches!(
            d.send(
                Tick::at_index(11),
                DroneCommand::CameraTilt { tilt_deg: f32::NAN }
            ),
            Err(SimError::NonFiniteTilt { .. })
        ));
    }
}
