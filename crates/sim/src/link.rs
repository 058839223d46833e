//! The link between a `SimDrone` and the loop, as a real one behaves: the
//! fault schedule (packet loss both ways, pose loss, detection drop-outs,
//! gusts on the airframe) and the link's delays ([`LinkTiming`]).
//!
//! Contract: [`SimLink`] is the one place the simulator's samples become what
//! the loop sees and the loop's commands become what the drone does (the
//! daemon's simulated backend goes through it, in lockstep and in real
//! time, by way of `mission::SimFlight`). Each tick `k`: the commands
//! queued at tick `k − 1 − command_delay_ticks` reach the drone, stamped `k − 1`
//! (unless tick `k − 1`'s packets were lost: then the drone flies on, and
//! after [`PCMD_HOLD_NS`] without a PCMD it hovers, as the Bebop does); the
//! gust of `k` acts on the airframe; the drone advances to `k`; its telemetry
//! (unless lost) arrives `telemetry_delay_ticks` later, stamped on arrival;
//! its pose (unless lost, on every `pose_every_ticks`-th tick) arrives
//! `pose_delay_ticks` later with its capture time and the truth at capture;
//! its detections (unless dropped) `detection_delay_ticks` later with their
//! frame's time. Deterministic: no clock, the faults are a schedule.

use std::collections::VecDeque;

use skyframe_mission::observer::PoseSample;
use skyframe_msgs::link::{DroneCommand, DroneLink, LinkInputs, PilotCommand};
use skyframe_msgs::{
    Detections, DroneCommandMsg, Pose, TelemetryMsg, Tick, TrackingState, UnknownCommandKind,
};

use crate::drone::{SimDrone, SimError};
use crate::faults::FaultSchedule;
use crate::scene::PoseSigma;

/// Why the link could not pass a sample or a command.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Command(#[from] UnknownCommandKind),
}

/// A Bebop without a new PCMD for this long hovers (the firmware's "very
/// short period"; the value the Bebop emulator model in
/// `docs/bebop-wire.md` §6 picks).
pub const PCMD_HOLD_NS: u64 = 500_000_000;

/// The link between the drone and the mission step, in ticks: a pose taken
/// at tick `k` (with `k` a multiple of `pose_every_ticks`) is handed over at
/// `k + pose_delay_ticks` with its own capture time; a telemetry sample at
/// `telemetry_delay_ticks` later, stamped when it arrives (as the Bebop
/// driver stamps it: the protocol carries no time); the commands of tick
/// `k` reach the drone at tick `k + 1 + command_delay_ticks`; the detections
/// of the frame of tick `k` at `k + detection_delay_ticks`, with the frame's
/// time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkTiming {
    pub pose_every_ticks: u64,
    pub pose_delay_ticks: u64,
    pub telemetry_delay_ticks: u64,
    pub command_delay_ticks: u64,
    pub detection_delay_ticks: u64,
}

impl LinkTiming {
    /// The simulator's own link: every sample within its tick.
    pub const FRESH: Self = Self {
        pose_every_ticks: 1,
        pose_delay_ticks: 0,
        telemetry_delay_ticks: 0,
        command_delay_ticks: 0,
        detection_delay_ticks: 0,
    };
    /// The Bebop's link as `bebop_run` sees it on two loaded cores: the
    /// video pose at 10 Hz, 267 ms after capture; telemetry and commands
    /// 100 ms late (the emulator renders a frame between sampling the
    /// telemetry and sending it, and between receiving a PCMD and obeying
    /// it; the driver sends PCMDs at 40 Hz). Detections come from the same
    /// video, as late as the pose.
    pub const BEBOP: Self = Self {
        pose_every_ticks: 3,
        pose_delay_ticks: 8,
        telemetry_delay_ticks: 3,
        command_delay_ticks: 3,
        detection_delay_ticks: 8,
    };
}

impl LinkTiming {
    /// A real Bebop 2's link as the simulator models it by default: the
    /// video pose at 10 Hz, 267 ms after capture (the video's delay, as
    /// [`Self::BEBOP`]); telemetry and commands one tick (33 ms) late — Wi-Fi
    /// and the driver's 40 Hz PCMD send. (`BEBOP`'s 100 ms for those is the
    /// emulator's: it renders a frame between sampling and sending.) The
    /// detections come from the same video and are as late as its pose (the
    /// detector's own time on the companion computer comes on top on a real
    /// flight; it depends on the detector, so it is not modelled).
    pub const DRONE: Self = Self {
        pose_every_ticks: 3,
        pose_delay_ticks: 8,
        telemetry_delay_ticks: 1,
        command_delay_ticks: 1,
        detection_delay_ticks: 8,
    };
}

/// Which link a simulated flight flies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SimLinkKind {
    /// [`LinkTiming::DRONE`]: the pose a video latency late, as on a real
    /// flight.
    #[default]
    Drone,
    /// [`LinkTiming::FRESH`]: every sample within its tick — kinder than
    /// any drone, for debugging.
    Exact,
}

impl SimLinkKind {
    /// The link's timing.
    pub fn timing(self) -> LinkTiming {
        match self {
            Self::Drone => LinkTiming::DRONE,
            Self::Exact => LinkTiming::FRESH,
        }
    }

    /// The link whose timing `timing` is; `None` for any other timing.
    pub fn from_timing(timing: LinkTiming) -> Option<Self> {
        [Self::Drone, Self::Exact]
            .into_iter()
            .find(|link| link.timing() == timing)
    }
}

impl std::str::FromStr for SimLinkKind {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "drone" => Ok(Self::Drone),
            "exact" => Ok(Self::Exact),
            other => Err(format!("{other:?}: must be `drone` or `exact`")),
        }
    }
}

/// Which faults a mission flies with.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Faults {
    #[default]
    None,
    /// `FaultSchedule::random` of the mission's seed.
    Random,
    Schedule(FaultSchedule),
}

impl Faults {
    /// The schedule a mission with `seed` flies.
    pub fn schedule(&self, seed: u64) -> FaultSchedule {
        match self {
            Self::None => FaultSchedule::default(),
            Self::Random => FaultSchedule::random(seed),
            Self::Schedule(schedule) => schedule.clone(),
        }
    }
}

/// The marker pose as the loop's `pose` topic carries it (yaw as a rotation
/// about world z), with the covariance its noise really has (`sigma`, the
/// scene's `NoiseConfig::pose_sigma`). The simulator node publishes exactly
/// this, so the lockstep mission and the daemon see the same bits.
pub fn pose_message(pose: &PoseSample, sigma: PoseSigma) -> Pose {
    let half_yaw = 0.5 * pose.yaw_rad;
    let position_var_m2 = sigma.position_m * sigma.position_m;
    let rotation_var_rad2 = sigma.yaw_rad * sigma.yaw_rad;
    Pose {
        t_ns: pose.t_ns,
        world_from_body_translation_m: pose.position_m,
        world_from_body_rotation_xyzw: [0.0, 0.0, half_yaw.sin(), half_yaw.cos()],
        covariance_diag: [
            position_var_m2,
            position_var_m2,
            position_var_m2,
            rotation_var_rad2,
            rotation_var_rad2,
            rotation_var_rad2,
        ],
        tracking_state: TrackingState::Tracking as u8,
        _reserved: [0; 7],
    }
}

/// What reached the loop this tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Arrivals {
    pub telemetry: Option<TelemetryMsg>,
    /// The pose, with the true position when it was captured.
    pub pose: Option<(Pose, [f64; 3])>,
    pub detections: Option<Detections>,
}

/// The simulated link (module contract).
#[derive(Debug, Clone)]
pub struct SimLink {
    faults: FaultSchedule,
    timing: LinkTiming,
    pose_sigma: PoseSigma,
    /// Deliver `TakePhoto` to the drone (rendering the photo is costly).
    photos: bool,
    last_pcmd_ns: u64,
    firmware_hover: bool,
    commands_in_flight: VecDeque<Vec<DroneCommandMsg>>,
    telemetry_in_flight: VecDeque<(u64, TelemetryMsg)>,
    poses_in_flight: VecDeque<(u64, Pose, [f64; 3])>,
    detections_in_flight: VecDeque<(u64, Detections)>,
}

impl SimLink {
    /// A link with `faults` and `timing`; poses carry `pose_sigma` as their
    /// covariance; `photos` false drops `TakePhoto` (no photo rendered).
    pub fn new(
        faults: FaultSchedule,
        timing: LinkTiming,
        pose_sigma: PoseSigma,
        photos: bool,
    ) -> Self {
        Self {
            faults,
            timing,
            pose_sigma,
            photos,
            last_pcmd_ns: 0,
            firmware_hover: false,
            commands_in_flight: VecDeque::new(),
            telemetry_in_flight: VecDeque::new(),
            poses_in_flight: VecDeque::new(),
            detections_in_flight: VecDeque::new(),
        }
    }

    /// The fault schedule the link flies.
    pub fn faults(&self) -> &FaultSchedule {
        &self.faults
    }

    /// Tick `tick` of the link: the due commands reach `drone` (sent at the
    /// previous tick), `commands` (the loop's newest, from the previous tick)
    /// join the queue, the drone advances to `tick`, and what reaches the loop
    /// is returned with the drone's own outputs (frames, the photo).
    pub fn tick(
        &mut self,
        drone: &mut SimDrone,
        tick: Tick,
        commands: Vec<DroneCommandMsg>,
    ) -> Result<(LinkInputs, Arrivals), LinkError> {
        let index = tick.index;
        if index > 0 {
            self.commands_in_flight.push_back(commands);
            let due = if self.commands_in_flight.len() as u64 > self.timing.command_delay_ticks {
                self.commands_in_flight.pop_front().unwrap_or_default()
            } else {
                Vec::new()
            };
            self.deliver(drone, Tick::at_index(index - 1), due)?;
        }
        let active = self.faults.at(tick.t_s());
        drone.set_gust(active.gust_m_s2);
        let polled = drone.poll(tick)?;
        let mut arrivals = Arrivals::default();
        // A faulty channel loses its samples; the loop keeps the last one it had.
        if let Some(telemetry) = polled.telemetry
            && !active.packet_loss
        {
            let mut message = TelemetryMsg::from(telemetry);
            let delay_ns = Tick::at_index(self.timing.telemetry_delay_ticks).t_ns;
            // Each field arrives with the sample (the Bebop stamps on arrival).
            for t_ns in [
                &mut message.t_ns,
                &mut message.attitude_t_ns,
                &mut message.velocity_t_ns,
                &mut message.altitude_t_ns,
            ] {
                *t_ns = t_ns.saturating_add(delay_ns);
            }
            self.telemetry_in_flight
                .push_back((index + self.timing.telemetry_delay_ticks, message));
        }
        while let Some(&(due, message)) = self.telemetry_in_flight.front()
            && due <= index
        {
            arrivals.telemetry = Some(message);
            self.telemetry_in_flight.pop_front();
        }
        if let Some((pose, truth_m)) = drone.take_pose_and_truth()
            && !active.pose_loss
            && index.is_multiple_of(self.timing.pose_every_ticks.max(1))
        {
            self.poses_in_flight.push_back((
                index + self.timing.pose_delay_ticks,
                pose_message(&pose, self.pose_sigma),
                truth_m,
            ));
        }
        while let Some(&(due, pose, truth_m)) = self.poses_in_flight.front()
            && due <= index
        {
            arrivals.pose = Some((pose, truth_m));
            self.poses_in_flight.pop_front();
        }
        if let Some(detections) = drone.take_detections()
            && !active.detection_dropout
        {
            self.detections_in_flight
                .push_back((index + self.timing.detection_delay_ticks, detections));
        }
        // The newest due frame's detections (one a tick; a frame is never
        // superseded by an older one).
        while let Some((due, _)) = self.detections_in_flight.front()
            && *due <= index
        {
            arrivals.detections = self.detections_in_flight.pop_front().map(|(_, d)| d);
        }
        Ok((polled, arrivals))
    }

    /// `commands` sent at `sent_at` reach the drone, unless that tick's
    /// packets were lost (module contract).
    fn deliver(
        &mut self,
        drone: &mut SimDrone,
        sent_at: Tick,
        commands: Vec<DroneCommandMsg>,
    ) -> Result<(), LinkError> {
        if self.faults.at(sent_at.t_s()).packet_loss {
            // The Bebop's own link-loss behaviour (docs/sim.md, Faults):
            // without a PCMD for a short hold time it hovers.
            if !self.firmware_hover
                && sent_at.t_ns.saturating_sub(self.last_pcmd_ns) >= PCMD_HOLD_NS
            {
                drone.send(sent_at, DroneCommand::Pilot(PilotCommand::HOVER))?;
                self.firmware_hover = true;
            }
            return Ok(());
        }
        for message in commands {
            match message.command()? {
                Some(DroneCommand::TakePhoto) if !self.photos => {}
                Some(command) => {
                    if matches!(command, DroneCommand::Pilot(_)) {
                        self.last_pcmd_ns = sent_at.t_ns;
                        self.firmware_hover = false;
                    }
                    drone.send(sent_at, command)?;
                }
                None => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scene;
    use skyframe_mission::airframe::DynamicsParams;

    /// The drone's link hands each frame's detections over
    /// `detection_delay_ticks` later than the exact link does, with the
    /// frame's own time, in order and none lost.
    #[test]
    fn detections_arrive_as_late_as_the_link_says_with_their_frame_s_time() {
        let arrivals = |timing: LinkTiming| {
            let scene = Scene::builtin("three-people").unwrap();
            let sigma = scene.noise.pose_sigma();
            let mut drone = SimDrone::new(scene, DynamicsParams::default(), 3).unwrap();
            let mut link = SimLink::new(FaultSchedule::default(), timing, sigma, false);
            let mut arrived = Vec::new();
            for index in 0..60 {
                let (_, got) = link
                    .tick(&mut drone, Tick::at_index(index), Vec::new())
                    .unwrap();
                if let Some(detections) = got.detections {
                    arrived.push((index, detections.t_ns));
                }
            }
            arrived
        };
        let exact = arrivals(LinkTiming::FRESH);
        let late = arrivals(LinkTiming::DRONE);
        let delay = LinkTiming::DRONE.detection_delay_ticks;
        assert_eq!(delay, 8);
        let expected: Vec<(u64, u64)> = exact
            .iter()
            .map(|&(index, t_ns)| (index + delay, t_ns))
            .filter(|&(index, _)| index < 60)
            .collect();
        assert!(expected.len() >= 20, "{}", expected.len());
        assert_eq!(late, expected);
    }
}
