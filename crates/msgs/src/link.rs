//! The drone as a trait: what the loop sends to a drone and what it gets back.
//!
//! Contract: `DroneLink` is implemented by the Bebop 2 driver (`bebop`) and by
//! the simulator (`sim`); nothing above `runtime` knows which one is flying.
//! Time is injected: every call receives the loop's `Tick`, and a simulated
//! link advances its world to exactly `tick.t_ns`, so a lockstep run is
//! deterministic. A link never blocks the loop for longer than a poll.

use crate::Tick;

/// A pilot command as the Bebop 2 takes it (ARCommands `Piloting.PCMD`):
/// each axis a signed percentage of the drone's configured maximum.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PilotCommand {
    /// Roll: + right, as % of max tilt, in [-100, 100].
    pub roll_pct: i8,
    /// Pitch: + forward (nose down), as % of max tilt, in [-100, 100].
    pub pitch_pct: i8,
    /// Yaw: + clockwise seen from above, as % of max rotation speed.
    pub yaw_pct: i8,
    /// Gaz: + up, as % of max vertical speed.
    pub gaz_pct: i8,
    /// 1 when roll and pitch are to be applied, 0 to ignore them (hover).
    pub flag: u8,
}

impl PilotCommand {
    /// Hold position: all axes zero, roll/pitch ignored.
    pub const HOVER: Self = Self {
        roll_pct: 0,
        pitch_pct: 0,
        yaw_pct: 0,
        gaz_pct: 0,
        flag: 0,
    };
}

/// Everything the loop can ask of a drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DroneCommand {
    TakeOff,
    Land,
    /// Cut the motors now. Only for a crash or an operator's order.
    Emergency,
    Pilot(PilotCommand),
    /// Set the (virtual) camera tilt, degrees, + up.
    CameraTilt {
        tilt_deg: f32,
    },
    TakePhoto,
}

/// The drone's flying state as the Bebop 2 reports it (ARCommands
/// `PilotingState.FlyingStateChanged`, same numbering).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FlyingState {
    #[default]
    Landed = 0,
    TakingOff = 1,
    Hovering = 2,
    Flying = 3,
    Landing = 4,
    Emergency = 5,
    UserTakeOff = 6,
    MotorRamping = 7,
    EmergencyLanding = 8,
}

/// One telemetry sample (the Bebop 2 sends these at about 5 Hz).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    /// When the newest of its fields arrived, on the loop clock (the link's
    /// sign of life).
    pub t_ns: u64,
    /// When the attitude, the velocity and the altitude each arrived, on the
    /// loop clock: the Bebop sends them as separate messages, and a lossy link
    /// loses one without the others, so a field may be older than `t_ns`
    /// (held from an earlier sample). A consumer takes a field as a new
    /// measurement only when its own time has moved on.
    pub attitude_t_ns: u64,
    pub velocity_t_ns: u64,
    pub altitude_t_ns: u64,
    pub flying_state: FlyingState,
    /// Attitude, radians: roll + right wing down, pitch + nose up, yaw + from
    /// north/world x towards world y (right-handed about z up).
    pub roll_rad: f32,
    pub pitch_rad: f32,
    pub yaw_rad: f32,
    /// Velocity in the world frame (x, y, z up), m/s.
    pub velocity_world_m_s: [f32; 3],
    /// Height above take-off, m.
    pub altitude_m: f32,
    /// The camera's tilt as the drone reports it (the Bebop's
    /// `CameraState.OrientationV2`), degrees, + up; 0 until reported.
    /// Marker and VO poses need it whenever the camera is tilted.
    pub camera_tilt_deg: f32,
    pub battery_pct: u8,
}

impl Telemetry {
    /// A sample whose every field was measured at `t_ns` (the simulator's,
    /// and any source that sends them together).
    pub fn measured_at(t_ns: u64) -> Self {
        Self {
            t_ns,
            attitude_t_ns: t_ns,
            velocity_t_ns: t_ns,
            altitude_t_ns: t_ns,
            ..Self::default()
        }
    }
}

/// One camera frame, 8-bit BGR, row-major, top-left origin.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraFrame {
    /// Capture time on the loop clock.
    pub t_ns: u64,
    pub width_px: u32,
    pub height_px: u32,
    /// The macroblocks lost video packets damaged, concealed here or
    /// inherited from a damaged reference; all zero for a picture that
    /// arrived whole, and for rendered or camera frames.
    pub damaged_mbs: crate::DamagedMacroblocks,
    pub bgr: Vec<u8>,
}

/// What one poll of a link brought in. Empty fields mean nothing new.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LinkInputs {
    pub telemetry: Option<Telemetry>,
    pub frame: Option<CameraFrame>,
    /// The photo the drone took since the last poll, if any.
    pub photo: Option<CameraFrame>,
}

/// A camera frame a simulated world left unrendered
/// ([`DroneLink::take_deferred_frame`]): calling it renders the picture.
pub type DeferredFrame = Box<dyn FnOnce() -> CameraFrame + Send>;

/// A drone the loop can fly.
pub trait DroneLink {
    type Error: std::error::Error + Send + Sync + 'static;

    /// Queue a command; a pilot command holds until the next one.
    fn send(&mut self, tick: Tick, command: DroneCommand) -> Result<(), Self::Error>;

    /// Collect what arrived up to `tick` (a simulator advances to it first).
    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, Self::Error>;

    /// The frame of the last `poll` that the world left for its caller to
    /// render elsewhere (the Bebop emulator renders it on its video thread,
    /// so that rendering never delays the telemetry and the commands on its
    /// radio thread). `None`, the default, for a world that renders in
    /// `poll` or had no frame.
    fn take_deferred_frame(&mut self) -> Option<DeferredFrame> {
        None
    }
}
