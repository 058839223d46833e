//! Message types shared by every skyframe node.
//!
//! Contract: plain, fixed-size, `#[repr(C)]` values with no heap and no I/O, so
//! they can cross process boundaries by shared memory and be recorded and
//! replayed bit for bit. With the cargo feature `zero-copy` (turned on only by
//! the `runtime` crate, so the pure crates and the simulator never build
//! iceoryx2) every topic payload derives iceoryx2's `ZeroCopySend` with an
//! explicit, stable `type_name`, so two processes built from different crates
//! still agree on the type. Every message carries exactly one absolute
//! timestamp, `t_ns`, on the loop's clock; other times inside it are relative
//! to that one. Topic names live in [`topics`]. With the feature `serde`
//! the payloads derive serde's traits, for the recorder.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

pub mod link;

/// One tick of the deterministic control loop: its index since start and its
/// time on the loop clock. Every `step` below `runtime` receives one of these
/// instead of reading a clock.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::Tick")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Tick {
    pub index: u64,
    pub t_ns: u64,
}

impl Tick {
    /// The loop's rate. The loop is fixed at 30 Hz by design (paper §II).
    pub const RATE_HZ: u64 = 30;
    /// Nanoseconds between ticks (33 333 333 ns at 30 Hz; the loop uses
    /// absolute deadlines `index * PERIOD_NS`, so the truncation never drifts
    /// by more than a nanosecond).
    pub const PERIOD_NS: u64 = 1_000_000_000 / Self::RATE_HZ;

    /// The tick with the given index, at its nominal deadline.
    pub fn at_index(index: u64) -> Self {
        Self {
            index,
            t_ns: index * 1_000_000_000 / Self::RATE_HZ,
        }
    }

    /// The tick's time in seconds.
    pub fn t_s(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }
}

/// The most detections one frame can carry. Bounded so a message has a fixed
/// size; a detector that finds more keeps the most confident.
pub const MAX_DETECTIONS: usize = 32;

/// One detected person: an axis-aligned box in image pixels (origin top-left,
/// x right, y down) with the detector's confidence in [0, 1].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::DetectionBox")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DetectionBox {
    pub u0_px: f32,
    pub v0_px: f32,
    pub u1_px: f32,
    pub v1_px: f32,
    pub confidence: f32,
    /// Track id kept across frames by the tracker; 0 when untracked.
    pub track_id: u32,
}

/// The detections of one camera frame (topic [`topics::DETECTIONS`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::Detections")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Detections {
    /// Capture time of the frame the detections come from.
    pub t_ns: u64,
    pub image_width_px: u32,
    pub image_height_px: u32,
    pub count: u32,
    pub boxes: [DetectionBox; MAX_DETECTIONS],
}

impl Default for Detections {
    fn default() -> Self {
        Self {
            t_ns: 0,
            image_width_px: 0,
            image_height_px: 0,
            count: 0,
            boxes: [DetectionBox::default(); MAX_DETECTIONS],
        }
    }
}

impl Detections {
    /// The valid boxes (at most `MAX_DETECTIONS`, whatever `count` claims).
    pub fn boxes(&self) -> &[DetectionBox] {
        let count = (self.count as usize).min(MAX_DETECTIONS);
        &self.boxes[..count]
    }

    /// The boxes' corners [u0, v0, u1, v1], px, as f64 (what scoring and the viewpoint
    /// model take).
    pub fn corners_px(&self) -> Vec<[f64; 4]> {
        self.boxes()
            .iter()
            .map(|b| [b.u0_px, b.v0_px, b.u1_px, b.v1_px].map(f64::from))
            .collect()
    }
}

/// How far a pose estimate can be trusted (stored as its `u8` code in
/// [`Pose::tracking_state`], since a message must accept any byte).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrackingState {
    /// No estimate: the pose fields are meaningless.
    #[default]
    Lost = 0,
    /// Dead reckoning from telemetry only; drifts.
    Degraded = 1,
    /// Anchored to the marker (or visual odometry anchored to it).
    Tracking = 2,
}

impl TrackingState {
    /// The state for a wire code; `None` for a code no sender should produce.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Lost),
            1 => Some(Self::Degraded),
            2 => Some(Self::Tracking),
            _ => None,
        }
    }
}

/// The drone body's pose in the world frame (topic [`topics::POSE`]).
/// `world_from_body` maps body coordinates into the world: a point `p_body`
/// lands at `R(q) p_body + t`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::Pose")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Pose {
    /// When the pose was valid (the capture time of the frame it came from).
    pub t_ns: u64,
    /// Translation of `world_from_body`, m (world x, y, z up).
    pub world_from_body_translation_m: [f64; 3],
    /// Rotation of `world_from_body` as a unit quaternion, [x, y, z, w].
    pub world_from_body_rotation_xyzw: [f64; 4],
    /// Diagonal of the covariance: x, y, z in m², then roll, pitch, yaw in rad².
    pub covariance_diag: [f64; 6],
    /// A [`TrackingState`] code.
    pub tracking_state: u8,
    pub _reserved: [u8; 7],
}

impl Pose {
    /// The tracking state, or `None` for an unknown code.
    pub fn tracking(&self) -> Option<TrackingState> {
        TrackingState::from_code(self.tracking_state)
    }

    /// Yaw of the body about world z, rad, from the quaternion.
    pub fn yaw_rad(&self) -> f64 {
        let [x, y, z, w] = self.world_from_body_rotation_xyzw;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// A telemetry sample on the wire (topic [`topics::TELEMETRY`]): the same
/// fields as [`link::Telemetry`], with the flying state as its raw
/// `u8` code so that any byte a sender writes is a valid message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::TelemetryMsg")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TelemetryMsg {
    /// `link::Telemetry::t_ns`: when the newest field arrived.
    pub t_ns: u64,
    /// `link::Telemetry::attitude_t_ns` and the others: when each field
    /// arrived, at most `t_ns`.
    pub attitude_t_ns: u64,
    pub velocity_t_ns: u64,
    pub altitude_t_ns: u64,
    pub roll_rad: f32,
    pub pitch_rad: f32,
    pub yaw_rad: f32,
    pub velocity_world_m_s: [f32; 3],
    pub altitude_m: f32,
    /// `link::Telemetry::camera_tilt_deg`: the camera's tilt as the drone
    /// reports it, degrees, + up.
    pub camera_tilt_deg: f32,
    /// A [`link::FlyingState`] code (ARCommands numbering).
    pub flying_state: u8,
    pub battery_pct: u8,
    pub _reserved: [u8; 6],
}

impl TelemetryMsg {
    /// A sample whose every field was measured at `t_ns`.
    pub fn measured_at(t_ns: u64) -> Self {
        Self::from(link::Telemetry::measured_at(t_ns))
    }
}

/// A flying-state code no Bebop 2 firmware sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("telemetry field `flying_state` has unknown code {0}")]
pub struct UnknownFlyingState(pub u8);

impl From<link::Telemetry> for TelemetryMsg {
    fn from(value: link::Telemetry) -> Self {
        Self {
            t_ns: value.t_ns,
            attitude_t_ns: value.attitude_t_ns,
            velocity_t_ns: value.velocity_t_ns,
            altitude_t_ns: value.altitude_t_ns,
            roll_rad: value.roll_rad,
            pitch_rad: value.pitch_rad,
            yaw_rad: value.yaw_rad,
            velocity_world_m_s: value.velocity_world_m_s,
            altitude_m: value.altitude_m,
            camera_tilt_deg: value.camera_tilt_deg,
            flying_state: value.flying_state as u8,
            battery_pct: value.battery_pct,
            _reserved: [0; 6],
        }
    }
}

impl TryFrom<TelemetryMsg> for link::Telemetry {
    type Error = UnknownFlyingState;

    fn try_from(value: TelemetryMsg) -> Result<Self, Self::Error> {
        use link::FlyingState as F;
        let flying_state = match value.flying_state {
            0 => F::Landed,
            1 => F::TakingOff,
            2 => F::Hovering,
            3 => F::Flying,
            4 => F::Landing,
            5 => F::Emergency,
            6 => F::UserTakeOff,
            7 => F::MotorRamping,
            8 => F::EmergencyLanding,
            code => return Err(UnknownFlyingState(code)),
        };
        Ok(Self {
            t_ns: value.t_ns,
            attitude_t_ns: value.attitude_t_ns,
            velocity_t_ns: value.velocity_t_ns,
            altitude_t_ns: value.altitude_t_ns,
            flying_state,
            roll_rad: value.roll_rad,
            pitch_rad: value.pitch_rad,
            yaw_rad: value.yaw_rad,
            velocity_world_m_s: value.velocity_world_m_s,
            altitude_m: value.altitude_m,
            camera_tilt_deg: value.camera_tilt_deg,
            battery_pct: value.battery_pct,
        })
    }
}

/// What a [`DroneCommandMsg`] asks for (its `kind` code).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DroneCommandKind {
    /// Nothing this tick: the previous pilot command holds.
    None = 0,
    TakeOff = 1,
    Land = 2,
    Emergency = 3,
    Pilot = 4,
    CameraTilt = 5,
    TakePhoto = 6,
}

/// A [`link::DroneCommand`] on the wire (topic [`topics::COMMAND`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::DroneCommandMsg")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DroneCommandMsg {
    /// The tick the command was decided on.
    pub t_ns: u64,
    /// A [`DroneCommandKind`] code.
    pub kind: u8,
    /// PCMD axes for `Pilot`: roll, pitch, yaw, gaz, % of their maxima.
    pub roll_pct: i8,
    pub pitch_pct: i8,
    pub yaw_pct: i8,
    pub gaz_pct: i8,
    /// PCMD flag for `Pilot`: 1 applies roll and pitch.
    pub flag: u8,
    pub _reserved: [u8; 2],
    /// Camera tilt for `CameraTilt`, degrees, + up.
    pub camera_tilt_deg: f32,
    pub _reserved2: [u8; 4],
}

/// A command code no sender should produce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("drone command field `kind` has unknown code {0}")]
pub struct UnknownCommandKind(pub u8);

impl DroneCommandMsg {
    /// "Nothing this tick" at `t_ns`.
    pub fn none(t_ns: u64) -> Self {
        Self {
            t_ns,
            ..Self::default()
        }
    }

    /// The wire form of `command` decided at `t_ns`.
    pub fn new(t_ns: u64, command: link::DroneCommand) -> Self {
        use link::DroneCommand as C;
        let mut msg = Self::none(t_ns);
        msg.kind = match command {
            C::TakeOff => DroneCommandKind::TakeOff,
            C::Land => DroneCommandKind::Land,
            C::Emergency => DroneCommandKind::Emergency,
            C::Pilot(pcmd) => {
                msg.roll_pct = pcmd.roll_pct;
                msg.pitch_pct = pcmd.pitch_pct;
                msg.yaw_pct = pcmd.yaw_pct;
                msg.gaz_pct = pcmd.gaz_pct;
                msg.flag = pcmd.flag;
                DroneCommandKind::Pilot
            }
            C::CameraTilt { tilt_deg } => {
                msg.camera_tilt_deg = tilt_deg;
                DroneCommandKind::CameraTilt
            }
            C::TakePhoto => DroneCommandKind::TakePhoto,
        } as u8;
        msg
    }

    /// The command, `Ok(None)` for "nothing this tick", or an error for an
    /// unknown `kind`.
    pub fn command(&self) -> Result<Option<link::DroneCommand>, UnknownCommandKind> {
        use link::DroneCommand as C;
        Ok(Some(match self.kind {
            0 => return Ok(None),
            1 => C::TakeOff,
            2 => C::Land,
            3 => C::Emergency,
            4 => C::Pilot(link::PilotCommand {
                roll_pct: self.roll_pct,
                pitch_pct: self.pitch_pct,
                yaw_pct: self.yaw_pct,
                gaz_pct: self.gaz_pct,
                flag: self.flag,
            }),
            5 => C::CameraTilt {
                tilt_deg: self.camera_tilt_deg,
            },
            6 => C::TakePhoto,
            code => return Err(UnknownCommandKind(code)),
        }))
    }
}

/// The phase the loop logic is in (stored as its code in
/// [`LoopStatus::phase`]).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MissionPhase {
    #[default]
    Idle = 0,
    TakingOff = 1,
    Climbing = 2,
    Searching = 3,
    Framing = 4,
    TakingPhoto = 5,
    Landing = 6,
    Done = 7,
    Failsafe = 8,
}

impl MissionPhase {
    /// The phase for a wire code; `None` for a code no sender should produce.
    pub fn from_code(code: u8) -> Option<Self> {
        use MissionPhase as P;
        [
            P::Idle,
            P::TakingOff,
            P::Climbing,
            P::Searching,
            P::Framing,
            P::TakingPhoto,
            P::Landing,
            P::Done,
            P::Failsafe,
        ]
        .into_iter()
        .find(|phase| *phase as u8 == code)
    }
}

/// The loop's health after each tick (topic [`topics::LOOP_STATUS`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::LoopStatus")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LoopStatus {
    /// The tick's nominal deadline on the loop clock.
    pub t_ns: u64,
    pub tick_index: u64,
    /// Ticks since start whose work began after the next tick's deadline.
    pub deadline_misses: u64,
    /// How late this tick woke after its deadline, ns.
    pub wake_late_ns: u64,
    /// How long this tick's loop logic took, ns.
    pub compute_ns: u64,
    /// A [`MissionPhase`] code.
    pub phase: u8,
    pub _reserved: [u8; 7],
}

/// What a node beside the loop (perception, slam-lite) has done since it
/// started (topics [`topics::PERCEPTION_STATUS`] and
/// [`topics::SLAM_STATUS`]). The counters only grow, so the newest sample
/// says everything the older ones did.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::NodeStatus")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct NodeStatus {
    /// Capture time of the newest frame the node took (0: none yet).
    pub t_ns: u64,
    /// Frames taken from the camera topic.
    pub frames_received: u64,
    /// Results published (one per processed frame).
    pub results_published: u64,
    /// Frames dropped unprocessed because a newer one arrived while the
    /// node was busy (the newest wins).
    pub frames_dropped: u64,
    /// Frames that failed (bad size, OpenCV error); each is logged.
    pub frame_errors: u64,
}

/// The Bebop 2 stream's frame size; a camera frame never holds more bytes.
pub const CAMERA_WIDTH_PX: u32 = 856;
pub const CAMERA_HEIGHT_PX: u32 = 480;
/// Bytes of one 8-bit BGR frame at the stream's size (1 232 640).
pub const CAMERA_FRAME_MAX_BYTES: usize = (CAMERA_WIDTH_PX * CAMERA_HEIGHT_PX * 3) as usize;

/// Which 16 × 16 pixel macroblocks of a picture lost video packets damaged:
/// concealed in it, or inherited from a damaged picture it was predicted
/// from. Bit `c` of `rows[r]` is the macroblock at pixels
/// `16c..16c + 16` × `16r..16r + 16`; the last row (31) and column (63)
/// also stand for every macroblock beyond them, so a bigger picture is
/// marked conservatively. All zero (the default) is a whole picture, as
/// every rendered or camera frame is. 856 × 480 is 54 × 30 macroblocks.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::DamagedMacroblocks")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DamagedMacroblocks {
    pub rows: [u64; DamagedMacroblocks::MAX_ROWS],
}

impl DamagedMacroblocks {
    pub const MAX_ROWS: usize = 32;
    pub const MAX_COLUMNS: usize = 64;
    /// A macroblock's side, px.
    pub const SIDE_PX: usize = 16;

    /// Marks the macroblock at (`row`, `column`), folded into the last row
    /// and column when beyond them.
    pub fn mark(&mut self, row: usize, column: usize) {
        let row = row.min(Self::MAX_ROWS - 1);
        let column = column.min(Self::MAX_COLUMNS - 1);
        self.rows[row] |= 1 << column;
    }

    /// Nothing damaged.
    pub fn is_whole(&self) -> bool {
        self.rows.iter().all(|&row| row == 0)
    }

    /// Damaged macroblocks (those folded into the last row or column count once).
    pub fn count(&self) -> u32 {
        self.rows.iter().map(|row| row.count_ones()).sum()
    }

    /// Whether a damaged macroblock lies in the pixel box `[min_px, max_px]`
    /// (x, y, inclusive) grown by `margin_mbs` macroblocks on every side. A
    /// box with a coordinate that is not a number counts as touching.
    pub fn touches_px(&self, min_px: [f64; 2], max_px: [f64; 2], margin_mbs: usize) -> bool {
        if self.is_whole() {
            return false;
        }
        if min_px.iter().chain(&max_px).any(|v| v.is_nan()) {
            return true;
        }
        // Saturating casts: negative coordinates give macroblock 0, huge
        // ones the last.
        let mb = |px: f64, last: usize| {
            ((px / Self::SIDE_PX as f64).floor().max(0.0) as usize).min(last)
        };
        let first_column = mb(min_px[0], Self::MAX_COLUMNS - 1).saturating_sub(margin_mbs);
        let last_column =
            (mb(max_px[0], Self::MAX_COLUMNS - 1) + margin_mbs).min(Self::MAX_COLUMNS - 1);
        let first_row = mb(min_px[1], Self::MAX_ROWS - 1).saturating_sub(margin_mbs);
        let last_row = (mb(max_px[1], Self::MAX_ROWS - 1) + margin_mbs).min(Self::MAX_ROWS - 1);
        if first_column > last_column || first_row > last_row {
            return false;
        }
        let width = last_column - first_column + 1;
        let columns = if width == Self::MAX_COLUMNS {
            u64::MAX
        } else {
            ((1u64 << width) - 1) << first_column
        };
        self.rows[first_row..=last_row]
            .iter()
            .any(|&row| row & columns != 0)
    }
}

/// The fixed header of a camera frame (topic [`topics::CAMERA_FRAME`]). The
/// pixels travel as the sample's `[u8]` payload of `height_px * width_px * 3`
/// BGR bytes, row-major, top-left origin; the service is created with a fixed
/// maximum of [`CAMERA_FRAME_MAX_BYTES`], so every buffer is preallocated in
/// shared memory and a loan never allocates.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("skyframe::CameraFrameHeader")
)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CameraFrameHeader {
    /// Capture time on the loop clock.
    pub t_ns: u64,
    pub width_px: u32,
    pub height_px: u32,
    /// `link::CameraFrame::damaged_mbs`: the macroblocks lost video
    /// packets damaged (all zero = whole).
    pub damaged_mbs: DamagedMacroblocks,
}

impl CameraFrameHeader {
    /// Bytes of the BGR payload this header describes, or `None` when it would
    /// exceed [`CAMERA_FRAME_MAX_BYTES`].
    pub fn payload_bytes(&self) -> Option<usize> {
        let bytes = (self.width_px as usize)
            .checked_mul(self.height_px as usize)?
            .checked_mul(3)?;
        (bytes <= CAMERA_FRAME_MAX_BYTES).then_some(bytes)
    }
}

/// The Bebop 2 video stream's pinhole camera (856×480, as calibrated by
/// bebop_autonomy; the rectified stream's distortion is near zero): the one
/// place these numbers are written. The viewpoint model's `Intrinsics::BEBOP2`
/// and slam-lite's `CameraModel::BEBOP2_STREAM` are built from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

/// See [`StreamCamera`].
pub const BEBOP2_STREAM_CAMERA: StreamCamera = StreamCamera {
    width_px: 856,
    height_px: 480,
    fx_px: 537.29,
    fy_px: 527.00,
    cx_px: 427.33,
    cy_px: 240.23,
};

/// Exactly what one tick of the loop read: the newest sample of every input
/// topic (held across ticks; its own `t_ns` tells its age) and whether a stop
/// (SIGTERM) was requested before the tick. The mission's step takes it as it
/// is, and the recorder stores it as the tick's exact inputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LoopInputs {
    pub tick: Tick,
    pub detections: Option<Detections>,
    pub pose: Option<Pose>,
    pub telemetry: Option<TelemetryMsg>,
    pub stop_requested: bool,
}

/// Topic names, in one place. A service's full name is namespaced per daemon
/// instance ([`topics::service_name`]) so two daemons, or two tests, on one
/// machine never cross-talk.
pub mod topics {
    /// [`crate::Detections`] from perception.
    pub const DETECTIONS: &str = "detections";
    /// [`crate::Pose`] from slam-lite (or the simulator's marker pose).
    pub const POSE: &str = "pose";
    /// [`crate::TelemetryMsg`] from the drone link.
    pub const TELEMETRY: &str = "telemetry";
    /// [`crate::DroneCommandMsg`] from the loop to the drone link.
    pub const COMMAND: &str = "command";
    /// [`crate::LoopStatus`] from the loop, every tick.
    pub const LOOP_STATUS: &str = "loop_status";
    /// [`crate::CameraFrameHeader`] + BGR bytes from the drone link.
    pub const CAMERA_FRAME: &str = "camera/frame";
    /// [`crate::NodeStatus`] from the perception node, whenever it changes.
    pub const PERCEPTION_STATUS: &str = "perception/status";
    /// [`crate::NodeStatus`] from the slam-lite node, whenever it changes.
    pub const SLAM_STATUS: &str = "slam/status";

    /// Every topic, for tools that list or record them all.
    pub const ALL: [&str; 8] = [
        DETECTIONS,
        POSE,
        TELEMETRY,
        COMMAND,
        LOOP_STATUS,
        CAMERA_FRAME,
        PERCEPTION_STATUS,
        SLAM_STATUS,
    ];

    /// The full service name of `topic` for the daemon `instance`:
    /// `skyframe/<instance>/<topic>`.
    pub fn service_name(instance: &str, topic: &str) -> String {
        format!("skyframe/{instance}/{topic}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_deadlines_do_not_drift() {
        // One hour of ticks lands exactly on the hour.
        let tick = Tick::at_index(30 * 3600);
        assert_eq!(tick.t_ns, 3600 * 1_000_000_000);
        assert_eq!(Tick::at_index(1).t_ns, 33_333_333);
    }

    #[test]
    fn boxes_never_exceed_capacity() {
        let detections = Detections {
            count: 1000,
            ..Default::default()
        };
        assert_eq!(detections.boxes().len(), MAX_DETECTIONS);
    }

    #[test]
    fn telemetry_round_trips_every_flying_state() {
        use link::FlyingState as F;
        for state in [
            F::Landed,
            F::TakingOff,
            F::Hovering,
            F::Flying,
            F::Landing,
            F::Emergency,
            F::UserTakeOff,
            F::MotorRamping,
            F::EmergencyLanding,
        ] {
            let telemetry = link::Telemetry {
                t_ns: 7,
                attitude_t_ns: 5,
                velocity_t_ns: 6,
                altitude_t_ns: 4,
                flying_state: state,
                roll_rad: 0.1,
                pitch_rad: -0.2,
                yaw_rad: 3.0,
                velocity_world_m_s: [1.0, 2.0, 3.0],
                altitude_m: 1.25,
                camera_tilt_deg: -12.5,
                battery_pct: 88,
            };
            let msg = TelemetryMsg::from(telemetry);
            assert_eq!(msg.flying_state, state as u8);
            assert_eq!(link::Telemetry::try_from(msg), Ok(telemetry));
        }
        let bad = TelemetryMsg {
            flying_state: 9,
            ..Default::default()
        };
        assert_eq!(link::Telemetry::try_from(bad), Err(UnknownFlyingState(9)));
    }

    #[test]
    fn commands_round_trip_and_unknown_kinds_are_errors() {
        use link::DroneCommand as C;
        let pcmd = link::PilotCommand {
            roll_pct: -100,
            pitch_pct: 5,
            yaw_pct: 100,
            gaz_pct: -7,
            flag: 1,
        };
        for command in [
            C::TakeOff,
            C::Land,
            C::Emergency,
            C::Pilot(pcmd),
            C::CameraTilt { tilt_deg: -12.5 },
            C::TakePhoto,
        ] {
            let msg = DroneCommandMsg::new(42, command);
            assert_eq!(msg.t_ns, 42);
            assert_eq!(msg.command(), Ok(Some(command)));
        }
        assert_eq!(DroneCommandMsg::none(1).command(), Ok(None));
        let bad = DroneCommandMsg {
            kind: 200,
            ..Default::default()
        };
        assert_eq!(bad.command(), Err(UnknownCommandKind(200)));
    }

    #[test]
    fn codes_map_back_to_their_enums() {
        for code in 0..=u8::MAX {
            if let Some(phase) = MissionPhase::from_code(code) {
                assert_eq!(phase as u8, code);
            }
            if let Some(state) = TrackingState::from_code(code) {
                assert_eq!(state as u8, code);
            }
        }
        assert_eq!(MissionPhase::from_code(8), Some(MissionPhase::Failsafe));
        assert_eq!(MissionPhase::from_code(9), None);
        assert_eq!(TrackingState::from_code(3), None);
    }

    #[test]
    fn yaw_from_quaternion() {
        let half = 0.3_f64;
        let pose = Pose {
            world_from_body_rotation_xyzw: [0.0, 0.0, half.sin(), half.cos()],
            ..Default::default()
        };
        assert!((pose.yaw_rad() - 0.6).abs() < 1e-12);
    }

    #[test]
    fn frame_header_bounds_its_payload() {
        let full = CameraFrameHeader {
            t_ns: 0,
            width_px: CAMERA_WIDTH_PX,
            height_px: CAMERA_HEIGHT_PX,
            damaged_mbs: DamagedMacroblocks::default(),
        };
        assert_eq!(full.payload_bytes(), Some(856 * 480 * 3));
        let too_big = CameraFrameHeader {
            height_px: CAMERA_HEIGHT_PX + 1,
            ..full
        };
        assert_eq!(too_big.payload_bytes(), None);
        let overflow = CameraFrameHeader {
            t_ns: 0,
            width_px: u32::MAX,
            height_px: u32::MAX,
            damaged_mbs: DamagedMacroblocks::default(),
        };
        assert_eq!(overflow.payload_bytes(), None);
    }

    #[test]
    fn damaged_macroblocks_answer_for_a_pixel_box_and_its_margin() {
        let mut damaged = DamagedMacroblocks::default();
        assert!(damaged.is_whole());
        assert!(!damaged.touches_px([0.0, 0.0], [855.0, 479.0], 1));
        // The macroblock at pixels 160..176 × 48..64.
        damaged.mark(3, 10);
        assert!(!damaged.is_whole());
        assert_eq!(damaged.count(), 1);
        assert!(damaged.touches_px([165.0, 50.0], [166.0, 51.0], 0));
        // Just left of it, and just below it: only with a margin.
        assert!(!damaged.touches_px([140.0, 50.0], [159.9, 60.0], 0));
        assert!(damaged.touches_px([140.0, 50.0], [159.9, 60.0], 1));
        assert!(!damaged.touches_px([160.0, 64.0], [175.0, 70.0], 0));
        assert!(damaged.touches_px([160.0, 64.0], [175.0, 70.0], 1));
        // Two macroblocks away is outside a one-macroblock margin.
        assert!(!damaged.touches_px([192.0, 96.0], [200.0, 100.0], 1));
        assert!(damaged.touches_px([f64::NAN, 0.0], [1.0, 1.0], 0));
        // Beyond the last row and column: folded into them.
        let mut far = DamagedMacroblocks::default();
        far.mark(40, 70);
        assert_eq!(far.rows[31], 1 << 63);
        assert!(far.touches_px([2000.0, 900.0], [2100.0, 950.0], 0));
        assert!(far.touches_px([-5.0, -5.0], [1e9, 1e9], 0));
        assert!(!far.touches_px([0.0, 0.0], [100.0, 100.0], 1));
    }

    #[test]
    fn topic_names_are_distinct_and_valid_in_service_names() {
        let mut names = topics::ALL.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), topics::ALL.len());
        for topic in topics::ALL {
            assert!(!topic.is_empty() && !topic.starts_with('/') && !topic.ends_with('/'));
            assert!(
                topic
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b == b'_' || b == b'/'),
                "{topic}"
            );
        }
    }

    #[test]
    fn service_names_are_namespaced() {
        assert_eq!(
            topics::service_name("test-7", topics::POSE),
            "skyframe/test-7/pose"
        );
    }

    #[cfg(feature = "zero-copy")]
    #[test]
    fn type_names_are_explicit() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY (test): `type_name` is unsafe only because a wrong name would
        // let two different types share a service; reading it is harmless.
        unsafe {
            assert_eq!(Detections::type_name(), "skyframe::Detections");
            assert_eq!(Pose::type_name(), "skyframe::Pose");
            assert_eq!(TelemetryMsg::type_name(), "skyframe::TelemetryMsg");
            assert_eq!(DroneCommandMsg::type_name(), "skyframe::DroneCommandMsg");
            assert_eq!(LoopStatus::type_name(), "skyframe::LoopStatus");
            assert_eq!(NodeStatus::type_name(), "skyframe::NodeStatus");
            assert_eq!(
                CameraFrameHeader::type_name(),
                "skyframe::CameraFrameHeader"
            );
        }
    }
}
