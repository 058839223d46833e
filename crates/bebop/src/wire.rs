//! ARCommands argument encoding shared by [`crate::command`] and [`crate::event`].
//!
//! Contract (docs/bebop-wire.md §3.2): a payload is `project u8, class u8,
//! command u16 LE`, then the arguments in XML order, packed, little-endian;
//! enums are i32 LE; strings are UTF-8 followed by one NUL. Reading never
//! panics: every read checks the remaining length and reports the field it was
//! reading. Floats must be finite both ways, so a NaN never enters the daemon
//! from the wire and never leaves it.

use thiserror::Error;

/// An ARCommands message (a command or an event): its id, where it travels,
/// and its arguments; the header, the framing and the encoding are shared.
pub trait Message {
    fn id(&self) -> CommandId;
    /// The buffer this message travels on (doc §3.3).
    fn buffer_id(&self) -> u8;
    /// Whether its buffer is acknowledged.
    fn acknowledged(&self) -> bool;
    /// Append the arguments (after the header) to `out`.
    fn write_args(&self, out: &mut Vec<u8>) -> Result<(), EncodeError>;

    /// DATA_WITH_ACK on an acknowledged buffer, DATA otherwise.
    fn frame_type(&self) -> crate::frame::FrameType {
        if self.acknowledged() {
            crate::frame::FrameType::DataWithAck
        } else {
            crate::frame::FrameType::Data
        }
    }

    /// Append the ARCommands payload (header and arguments) to `out`; on an
    /// error `out` is left as it was.
    fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let start = out.len();
        self.id().write(out);
        let result = self.write_args(out);
        if result.is_err() {
            out.truncate(start);
        }
        result
    }

    /// The ARCommands payload alone.
    fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        let mut out = Vec::with_capacity(16);
        self.encode_into(&mut out)?;
        Ok(out)
    }

    /// This message as a frame on its own buffer with sequence number `seq`.
    fn to_frame(&self, seq: u8) -> Result<crate::frame::Frame, EncodeError> {
        Ok(crate::frame::Frame {
            frame_type: self.frame_type(),
            buffer_id: self.buffer_id(),
            seq,
            payload: self.encode()?,
        })
    }
}

/// The 4-byte ARCommands header: which message this payload carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CommandId {
    /// Feature/project id: `common` = 0, `ardrone3` = 1.
    pub project: u8,
    pub class: u8,
    pub command: u16,
}

impl CommandId {
    pub const fn new(project: u8, class: u8, command: u16) -> Self {
        Self {
            project,
            class,
            command,
        }
    }

    /// Split a payload into its header and the argument bytes.
    pub fn split(payload: &[u8]) -> Result<(Self, &[u8]), DecodeError> {
        let Some((header, args)) = payload.split_first_chunk::<4>() else {
            return Err(DecodeError::HeaderTooShort { len: payload.len() });
        };
        let id = Self::new(
            header[0],
            header[1],
            u16::from_le_bytes([header[2], header[3]]),
        );
        Ok((id, args))
    }

    pub(crate) fn write(self, out: &mut Vec<u8>) {
        out.push(self.project);
        out.push(self.class);
        out.extend_from_slice(&self.command.to_le_bytes());
    }
}

/// Why an ARCommands payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("ARCommands header needs 4 bytes, payload has {len}")]
    HeaderTooShort { len: usize },
    #[error("payload ends inside argument `{field}`")]
    Truncated { field: &'static str },
    #[error("string argument `{field}` has no terminating NUL")]
    UnterminatedString { field: &'static str },
    #[error("string argument `{field}` is not UTF-8")]
    InvalidUtf8 { field: &'static str },
    #[error("argument `{field}` is not finite")]
    NonFinite { field: &'static str },
    #[error("enum argument `{field}` has unknown value {value}")]
    UnknownEnumValue { field: &'static str, value: i32 },
    #[error("{count} bytes follow the last argument of `{message}`")]
    TrailingBytes { message: &'static str, count: usize },
    /// A controller→drone command this codec does not model (the frame is
    /// still to be acked if it asks for it).
    #[error("unknown command (project {project}, class {class}, command {command})")]
    UnknownCommand {
        project: u8,
        class: u8,
        command: u16,
    },
}

/// Why a typed message could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("argument `{field}` is not finite")]
    NonFinite { field: &'static str },
    #[error("string argument `{field}` contains a NUL byte")]
    InteriorNul { field: &'static str },
    /// `Event::Unknown` carries no arguments, so it cannot be re-sent.
    #[error(
        "unknown event (project {project}, class {class}, command {command}) cannot be encoded"
    )]
    UnknownEvent {
        project: u8,
        class: u8,
        command: u16,
    },
}

/// Cursor over the argument bytes of one payload.
pub(crate) struct Reader<'a> {
    rest: &'a [u8],
}

impl<'a> Reader<'a> {
    pub(crate) fn new(args: &'a [u8]) -> Self {
        Self { rest: args }
    }

    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let (head, rest) = self
            .rest
            .split_first_chunk::<N>()
            .ok_or(DecodeError::Truncated { field })?;
        self.rest = rest;
        Ok(*head)
    }

    pub(crate) fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.take::<1>(field)?[0])
    }

    pub(crate) fn i8(&mut self, field: &'static str) -> Result<i8, DecodeError> {
        Ok(i8::from_le_bytes(self.take::<1>(field)?))
    }

    /// A u8 flag; any non-zero value means true, as the firmware reads it.
    pub(crate) fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        Ok(self.u8(field)? != 0)
    }

    pub(crate) fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take::<4>(field)?))
    }

    pub(crate) fn i32(&mut self, field: &'static str) -> Result<i32, DecodeError> {
        Ok(i32::from_le_bytes(self.take::<4>(field)?))
    }

    pub(crate) fn f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let value = f32::from_le_bytes(self.take::<4>(field)?);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(DecodeError::NonFinite { field })
        }
    }

    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        let value = f64::from_le_bytes(self.take::<8>(field)?);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(DecodeError::NonFinite { field })
        }
    }

    pub(crate) fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let nul = self
            .rest
            .iter()
            .position(|&b| b == 0)
            .ok_or(DecodeError::UnterminatedString { field })?;
        let (text, rest) = self.rest.split_at(nul);
        let text = std::str::from_utf8(text).map_err(|_| DecodeError::InvalidUtf8 { field })?;
        // `rest` starts with the NUL found above, so it is non-empty.
        self.rest = rest.get(1..).unwrap_or_default();
        Ok(text.to_owned())
    }

    pub(crate) fn enumeration<T>(
        &mut self,
        field: &'static str,
        from_wire: fn(i32) -> Option<T>,
    ) -> Result<T, DecodeError> {
        let value = self.i32(field)?;
        from_wire(value).ok_or(DecodeError::UnknownEnumValue { field, value })
    }

    /// The message must end exactly after its last argument.
    pub(crate) fn finish(self, message: &'static str) -> Result<(), DecodeError> {
        if self.rest.is_empty() {
            Ok(())
        } else {
            Err(DecodeError::TrailingBytes {
                message,
                count: self.rest.len(),
            })
        }
    }
}

pub(crate) fn put_f32(
    out: &mut Vec<u8>,
    field: &'static str,
    value: f32,
) -> Result<(), EncodeError> {
    if !value.is_finite() {
        return Err(EncodeError::NonFinite { field });
    }
    out.extend_from_slice(&value.to_le_bytes());
    Ok(())
}

pub(crate) fn put_f64(
    out: &mut Vec<u8>,
    field: &'static str,
    value: f64,
) -> Result<(), EncodeError> {
    if !value.is_finite() {
        return Err(EncodeError::NonFinite { field });
    }
    out.extend_from_slice(&value.to_le_bytes());
    Ok(())
}

pub(crate) fn put_string(
    out: &mut Vec<u8>,
    field: &'static str,
    value: &str,
) -> Result<(), EncodeError> {
    if value.as_bytes().contains(&0) {
        return Err(EncodeError::InteriorNul { field });
    }
    out.extend_from_slice(value.as_bytes());
    out.push(0);
    Ok(())
}

pub(crate) fn put_enum(out: &mut Vec<u8>, value: i32) {
    out.extend_from_slice(&value.to_le_bytes());
}

/// A fieldless enum carried on the wire as i32 (its 0-based position in the
/// legacy XML list).
macro_rules! wire_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[repr(i32)]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            /// Every value, in wire order.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            pub const fn to_wire(self) -> i32 {
                self as i32
            }

            pub const fn from_wire(value: i32) -> Option<Self> {
                match value {
                    $($value => Some(Self::$variant),)+
                    _ => None,
                }
            }
        }
    };
}
pub(crate) use wire_enum;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_project_class_then_u16_le_command() {
        let (id, args) = CommandId::split(&[1, 4, 0x08, 0x01, 0xaa]).unwrap();
        assert_eq!(id, CommandId::new(1, 4, 0x0108));
        assert_eq!(args, &[0xaa]);
        assert_eq!(
            CommandId::split(&[1, 4, 8]),
            Err(DecodeError::HeaderTooShort { len: 3 })
        );
    }

    #[test]
    fn strings_need_nul_and_utf8() {
        let mut r = Reader::new(b"ab\0\0rest");
        assert_eq!(r.string("a").unwrap(), "ab");
        assert_eq!(r.string("b").unwrap(), "");
        assert_eq!(
            r.string("c"),
            Err(DecodeError::UnterminatedString { field: "c" })
        );
        let mut r = Reader::new(&[0xff, 0xfe, 0]);
        assert_eq!(r.string("d"), Err(DecodeError::InvalidUtf8 { field: "d" }));
    }

    #[test]
    fn floats_must_be_finite() {
        let nan = f32::NAN.to_le_bytes();
        let mut r = Reader::new(&nan);
        assert_eq!(r.f32("x"), Err(DecodeError::NonFinite { field: "x" }));
        let inf = f64::INFINITY.to_le_bytes();
        let mut r = Reader::new(&inf);
        assert_eq!(r.f64("y"), Err(DecodeError::NonFinite { field: "y" }));
        let mut out = Vec::new();
        assert_eq!(
            put_f32(&mut out, "z", f32::NEG_INFINITY),
            Err(EncodeError::NonFinite { field: "z" })
        );
        assert!(out.is_empty());
    }

    #[test]
    fn short_reads_name_the_field_and_trailing_bytes_are_rejected() {
        let mut r = Reader::new(&[1, 2, 3]);
        assert_eq!(r.u32("n"), Err(DecodeError::Truncated { field: "n" }));
        let r = Reader::new(&[1]);
        assert_eq!(
            r.finish("M"),
            Err(DecodeError::TrailingBytes {
                message: "M",
                count: 1
            })
        );
    }
}
