//! The TCP 44444 discovery handshake as JSON values, both sides, pure.
//!
//! Contract (docs/bebop-wire.md §1.2): the controller sends one JSON object (no
//! length prefix, no NUL) naming its UDP receive port `d2c_port` and its
//! video ports; the drone answers one JSON object followed by a single NUL
//! byte, with `status` (0 = accepted) and the drone's UDP receive port
//! `c2d_port`, which the controller must use. Parsing never panics: bad JSON,
//! a missing or out-of-range port or a refusal are typed errors naming the
//! field. `d2c_port` is accepted as a number or a string (node-bebop sends
//! `"43210"`); unknown keys are ignored on both sides, as the SDK does.

use serde::{Deserialize, Serialize};

/// The SDK's controller UDP receive port.
pub const DEFAULT_D2C_PORT: u16 = 43210;
/// The TCP discovery port of the drone.
pub const DISCOVERY_PORT: u16 = 44444;
/// The drone's UDP receive port as a real Bebop 2 announces it.
pub const DEFAULT_C2D_PORT: u16 = 54321;
/// Controller RTP / RTCP ports (ARStream2).
pub const CLIENT_STREAM_PORT: u16 = 55004;
pub const CLIENT_CONTROL_PORT: u16 = 55005;
/// Drone RTP / RTCP source ports.
pub const SERVER_STREAM_PORT: u16 = 5004;
pub const SERVER_CONTROL_PORT: u16 = 5005;
/// `status` the drone sends when another controller holds the session.
pub const STATUS_BUSY: i32 = -3999;

/// Why a handshake message was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HandshakeError {
    #[error("handshake JSON is invalid: {reason}")]
    Json { reason: String },
    #[error("handshake field `{field}` is missing")]
    Missing { field: &'static str },
    #[error("handshake field `{field}` = {value:?} is not a UDP port (1-65535)")]
    BadPort { field: &'static str, value: String },
    #[error("the drone refused the connection: status {status}")]
    Refused { status: i32 },
}

/// What the controller asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HandshakeRequest {
    pub d2c_port: u16,
    pub controller_type: String,
    pub controller_name: String,
    pub stream_port: Option<u16>,
    pub control_port: Option<u16>,
}

/// What the drone answers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HandshakeReply {
    pub status: i32,
    pub c2d_port: u16,
    pub stream_port: Option<u16>,
    pub control_port: Option<u16>,
    /// `c2d_user_port`: the drone's FTP media service (21 on a Bebop 2).
    pub user_port: Option<u16>,
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum PortValue {
    Number(i64),
    Text(String),
}

#[derive(Serialize, Deserialize, Default)]
struct RequestJson {
    #[serde(skip_serializing_if = "Option::is_none")]
    d2c_port: Option<PortValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    controller_type: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    controller_name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    arstream2_client_stream_port: Option<PortValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    arstream2_client_control_port: Option<PortValue>,
}

#[derive(Serialize, Deserialize)]
struct ReplyJson {
    status: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    c2d_port: Option<PortValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    arstream2_server_stream_port: Option<PortValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    arstream2_server_control_port: Option<PortValue>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    c2d_user_port: Option<PortValue>,
}

fn port(field: &'static str, value: Option<PortValue>) -> Result<Option<u16>, HandshakeError> {
    let text = match value {
        None => return Ok(None),
        Some(PortValue::Number(n)) => n.to_string(),
        Some(PortValue::Text(t)) => t,
    };
    match text.trim().parse::<u16>() {
        Ok(p) if p != 0 => Ok(Some(p)),
        _ => Err(HandshakeError::BadPort { field, value: text }),
    }
}

fn json_error(error: serde_json::Error) -> HandshakeError {
    HandshakeError::Json {
        reason: error.to_string(),
    }
}

impl HandshakeRequest {
    /// The request skyframe's driver sends; `stream_port` is where it
    /// receives RTP (RTCP is offered on the next port, as the SDK does).
    pub fn skyframe(d2c_port: u16, stream_port: Option<u16>) -> Self {
        Self {
            d2c_port,
            controller_type: "computer".into(),
            controller_name: "skyframe".into(),
            stream_port,
            control_port: stream_port.map(|p| p.saturating_add(1)),
        }
    }

    /// The JSON bytes, as the SDK writes them (no trailing NUL).
    pub fn to_bytes(&self) -> Result<Vec<u8>, HandshakeError> {
        serde_json::to_vec(&RequestJson {
            d2c_port: Some(PortValue::Number(i64::from(self.d2c_port))),
            controller_type: Some(self.controller_type.clone()),
            controller_name: Some(self.controller_name.clone()),
            arstream2_client_stream_port: self.stream_port.map(|p| PortValue::Number(p.into())),
            arstream2_client_control_port: self.control_port.map(|p| PortValue::Number(p.into())),
        })
        .map_err(json_error)
    }

    /// Parse what a controller sent (a trailing NUL or whitespace is allowed).
    pub fn parse(bytes: &[u8]) -> Result<Self, HandshakeError> {
        let json: RequestJson = serde_json::from_slice(trim_nul(bytes)).map_err(json_error)?;
        Ok(Self {
            d2c_port: port("d2c_port", json.d2c_port)?
                .ok_or(HandshakeError::Missing { field: "d2c_port" })?,
            controller_type: json.controller_type.unwrap_or_default(),
            controller_name: json.controller_name.unwrap_or_default(),
            stream_port: port(
                "arstream2_client_stream_port",
                json.arstream2_client_stream_port,
            )?,
            control_port: port(
                "arstream2_client_control_port",
                json.arstream2_client_control_port,
            )?,
        })
    }
}

impl HandshakeReply {
    /// An accepting reply with the drone's ports.
    pub fn accept(c2d_port: u16) -> Self {
        Self {
            status: 0,
            c2d_port,
            stream_port: Some(SERVER_STREAM_PORT),
            control_port: Some(SERVER_CONTROL_PORT),
            user_port: None,
        }
    }

    /// The JSON bytes followed by the NUL the drone sends.
    pub fn to_bytes(&self) -> Result<Vec<u8>, HandshakeError> {
        let mut bytes = serde_json::to_vec(&ReplyJson {
            status: Some(self.status),
            c2d_port: Some(PortValue::Number(i64::from(self.c2d_port))),
            arstream2_server_stream_port: self.stream_port.map(|p| PortValue::Number(p.into())),
            arstream2_server_control_port: self.control_port.map(|p| PortValue::Number(p.into())),
            c2d_user_port: self.user_port.map(|p| PortValue::Number(p.into())),
        })
        .map_err(json_error)?;
        bytes.push(0);
        Ok(bytes)
    }

    /// Parse the drone's reply; a non-zero status is [`HandshakeError::Refused`].
    pub fn parse(bytes: &[u8]) -> Result<Self, HandshakeError> {
        let json: ReplyJson = serde_json::from_slice(trim_nul(bytes)).map_err(json_error)?;
        let status = json
            .status
            .ok_or(HandshakeError::Missing { field: "status" })?;
        if status != 0 {
            return Err(HandshakeError::Refused { status });
        }
        Ok(Self {
            status,
            c2d_port: port("c2d_port", json.c2d_port)?
                .ok_or(HandshakeError::Missing { field: "c2d_port" })?,
            stream_port: port(
                "arstream2_server_stream_port",
                json.arstream2_server_stream_port,
            )?,
            control_port: port(
                "arstream2_server_control_port",
                json.arstream2_server_control_port,
            )?,
            user_port: port("c2d_user_port", json.c2d_user_port)?,
        })
    }
}

/// Whether `bytes` hold a complete reply (the drone ends it with NUL).
pub fn reply_complete(bytes: &[u8]) -> bool {
    bytes.contains(&0)
}

fn trim_nul(bytes: &[u8]) -> &[u8] {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    &bytes[..end]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_captured_reply_parses() {
        let captured = b"{ \"status\": 0, \"c2d_port\": 54321, \"c2d_update_port\": 51, \"c2d_user_port\": 21, \"qos_mode\": 0, \"arstream2_server_stream_port\": 5004, \"arstream2_server_control_port\": 5005 }\0";
        let reply = HandshakeReply::parse(captured).unwrap();
        assert_eq!(reply.c2d_port, 54321);
        assert_eq!(reply.stream_port, Some(5004));
        assert_eq!(reply.control_port, Some(5005));
        assert_eq!(reply.user_port, Some(21));
    }

    #[test]
    fn our_reply_ends_in_one_nul_and_round_trips() {
        let bytes = HandshakeReply::accept(54321).to_bytes().unwrap();
        assert_eq!(bytes.last(), Some(&0));
        assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1);
        // pyparrot drops the last character before json.loads.
        let pyparrot_view = &bytes[..bytes.len() - 1];
        assert!(serde_json::from_slice::<serde_json::Value>(pyparrot_view).is_ok());
        assert_eq!(
            HandshakeReply::parse(&bytes).unwrap(),
            HandshakeReply::accept(54321)
        );
    }

    #[test]
    fn requests_of_pyparrot_and_node_bebop_parse() {
        let pyparrot = br#"{"d2c_port": 43210, "controller_type": "computer", "controller_name": "pyparrot", "arstream2_client_stream_port": 55004, "arstream2_client_control_port": 55005}"#;
        let request = HandshakeRequest::parse(pyparrot).unwrap();
        assert_eq!(request.d2c_port, 43210);
        assert_eq!(request.stream_port, Some(55004));
        let node =
            br#"{"controller_type":"computer","controller_name":"node-bebop","d2c_port":"43210"}"#;
        assert_eq!(HandshakeRequest::parse(node).unwrap().d2c_port, 43210);
        let request = HandshakeRequest::skyframe(40000, Some(CLIENT_STREAM_PORT));
        assert_eq!(request.control_port, Some(CLIENT_CONTROL_PORT));
        let ours = request.to_bytes().unwrap();
        assert!(!ours.contains(&0), "the SDK sends no NUL");
        assert_eq!(HandshakeRequest::parse(&ours).unwrap(), request);
    }

    #[test]
    fn bad_fields_are_named() {
        let refused = HandshakeReply::parse(b"{\"status\": -3999}\0").unwrap_err();
        assert_eq!(refused, HandshakeError::Refused { status: -3999 });
        let missing = HandshakeReply::parse(b"{\"status\": 0}\0").unwrap_err();
        assert_eq!(missing, HandshakeError::Missing { field: "c2d_port" });
        for bad in [
            &b"{\"d2c_port\": 70000}"[..],
            b"{\"d2c_port\": \"x\"}",
            b"{\"d2c_port\": 0}",
        ] {
            assert!(
                matches!(
                    HandshakeRequest::parse(bad),
                    Err(HandshakeError::BadPort {
                        field: "d2c_port",
                        ..
                    })
                ),
                "{}",
                String::from_utf8_lossy(bad)
            );
        }
        assert!(matches!(
            HandshakeRequest::parse(b"{"),
            Err(HandshakeError::Json { .. })
        ));
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = HandshakeRequest::parse(&bytes);
            let _ = HandshakeReply::parse(&bytes);
        }
    }
}
