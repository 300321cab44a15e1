//! The wire protocol between orla and an environment server (`python -m orla.envserver SPEC`).
//!
//! This module is the one definition of the format; `python/orla/envserver.py` implements the
//! server side of it and its docstring points here. Every message is a little-endian `u32` length
//! of what follows, then a one-byte kind, then the body:
//!
//! | direction | kind | body |
//! |---|---|---|
//! | server → orla | `0` hello (sent once, unprompted) | UTF-8 JSON: [`Hello`] |
//! | server → orla | `1` observation (answers reset and step) | `f32` reward, `u8` terminated, `u8` truncated, `u16` object count, per object `u8` type and `f32` x0 y0 x1 y1 (pixels of the frame, x1/y1 exclusive), then the frame: height × width × 3 bytes, RGB, row-major |
//! | server → orla | `2` error | UTF-8 text: what failed in the server |
//! | orla → server | `1` reset | `u64` seed |
//! | orla → server | `2` step | `u32` action |
//! | orla → server | `3` close | (empty) |
//!
//! Everything a reply says is checked before orla acts on it ([`decode_reply`]): the length, the
//! hello's sizes and names, every object's type and box, the reward's finiteness and the frame's
//! exact length.

use serde::Deserialize;

use crate::{BBox, FrameSize, GoldObject};

/// The protocol version a hello must carry.
pub const PROTOCOL_VERSION: u32 = 1;

/// The most actions, object types and objects per frame a server may declare or send.
pub const MAX_ACTIONS: usize = 256;
/// See [`MAX_ACTIONS`].
pub const MAX_TYPES: usize = 64;
/// See [`MAX_ACTIONS`].
pub const MAX_OBJECTS: usize = 512;
/// The longest action or type name.
pub const MAX_NAME: usize = 64;
/// The largest hello or error message body.
pub const MAX_TEXT: usize = 64 * 1024;

/// Reply kinds.
const HELLO: u8 = 0;
const OBSERVATION: u8 = 1;
const ERROR: u8 = 2;

/// Request kinds.
const RESET: u8 = 1;
const STEP: u8 = 2;
const CLOSE: u8 = 3;

const OBJECT_BYTES: usize = 1 + 4 * 4;
const OBS_HEADER: usize = 4 + 1 + 1 + 2;

/// What the server says about its environment when it starts.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hello {
    /// Must be [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// Action names, by index (the environment's `Discrete` action space).
    pub action_names: Vec<String>,
    /// Object type names, by type id (empty when the environment lists no objects).
    pub type_names: Vec<String>,
    /// The type of the object the agent moves, if the environment knows it.
    pub agent_type: Option<u8>,
    /// Frame width after the server's resizing.
    pub width: u32,
    /// Frame height after the server's resizing.
    pub height: u32,
}

impl Hello {
    /// Check every field orla will act on.
    pub fn validate(&self, expected: FrameSize) -> Result<(), String> {
        if self.protocol != PROTOCOL_VERSION {
            return Err(format!(
                "the server speaks protocol {}, orla speaks {PROTOCOL_VERSION} (install the orla package of this build)",
                self.protocol
            ));
        }
        if self.action_names.is_empty() || self.action_names.len() > MAX_ACTIONS {
            return Err(format!(
                "{} actions declared (1..={MAX_ACTIONS} allowed; only Discrete action spaces are supported)",
                self.action_names.len()
            ));
        }
        if self.type_names.len() > MAX_TYPES {
            return Err(format!(
                "{} object types declared (at most {MAX_TYPES})",
                self.type_names.len()
            ));
        }
        for name in self.action_names.iter().chain(&self.type_names) {
            if name.is_empty() || name.len() > MAX_NAME || name.chars().any(char::is_control) {
                return Err(format!(
                    "bad action or type name {name:?} (1..={MAX_NAME} printable characters)"
                ));
            }
        }
        if let Some(t) = self.agent_type {
            if usize::from(t) >= self.type_names.len() {
                return Err(format!(
                    "agent type {t} is not one of the {} declared types",
                    self.type_names.len()
                ));
            }
        }
        let got = FrameSize {
            width: self.width,
            height: self.height,
        };
        if got != expected {
            return Err(format!(
                "frames of {}x{} announced, {}x{} expected from the spec",
                got.width, got.height, expected.width, expected.height
            ));
        }
        Ok(())
    }
}

/// A request from orla, encoded with its length prefix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Start an episode from this seed.
    Reset(u64),
    /// Apply this action.
    Step(u32),
    /// End the server.
    Close,
}

impl Request {
    /// The bytes on the wire.
    pub fn encode(self) -> Vec<u8> {
        let mut body = Vec::with_capacity(9);
        match self {
            Request::Reset(seed) => {
                body.push(RESET);
                body.extend_from_slice(&seed.to_le_bytes());
            }
            Request::Step(action) => {
                body.push(STEP);
                body.extend_from_slice(&action.to_le_bytes());
            }
            Request::Close => body.push(CLOSE),
        }
        let mut out = (body.len() as u32).to_le_bytes().to_vec();
        out.extend_from_slice(&body);
        out
    }
}

/// One observation: what a reset or a step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The reward of the transition (0 after a reset).
    pub reward: f32,
    /// The episode ended by the environment's rules.
    pub terminated: bool,
    /// The episode was cut by a step limit.
    pub truncated: bool,
    /// The gold objects, if the environment lists them.
    pub objects: Vec<GoldObject>,
    /// The frame, RGB, row-major.
    pub frame: Vec<u8>,
}

/// A decoded reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// The server's description of its environment.
    Hello(Hello),
    /// An observation.
    Observation(Observation),
    /// The server failed; its message.
    Error(String),
}

/// The largest reply body a server may send for frames of `size`.
pub fn max_reply_len(size: FrameSize) -> usize {
    (1 + OBS_HEADER + MAX_OBJECTS * OBJECT_BYTES + size.rgb_len()).max(1 + MAX_TEXT)
}

/// Decode one reply body (after the length prefix): frames must be of `size` and object types
/// below `num_types`.
pub fn decode_reply(body: &[u8], size: FrameSize, num_types: usize) -> Result<Reply, String> {
    let (&kind, rest) = body.split_first().ok_or("empty message")?;
    match kind {
        HELLO => {
            let text = text(rest, "hello")?;
            let hello: Hello = serde_json::from_str(text).map_err(|e| format!("malformed hello {text:?}: {e}"))?;
            Ok(Reply::Hello(hello))
        }
        ERROR => Ok(Reply::Error(text(rest, "error message")?.to_string())),
        OBSERVATION => decode_observation(rest, size, num_types).map(Reply::Observation),
        other => Err(format!("unknown message kind {other}")),
    }
}

fn text<'a>(bytes: &'a [u8], what: &str) -> Result<&'a str, String> {
    if bytes.len() > MAX_TEXT {
        return Err(format!("{what} of {} bytes (at most {MAX_TEXT})", bytes.len()));
    }
    std::str::from_utf8(bytes).map_err(|_| format!("{what} is not UTF-8"))
}

fn decode_observation(b: &[u8], size: FrameSize, num_types: usize) -> Result<Observation, String> {
    if b.len() < OBS_HEADER {
        return Err(format!("observation of {} bytes, shorter than its header", b.len()));
    }
    let reward = f32::from_le_bytes(b[0..4].try_into().expect("4 bytes"));
    if !reward.is_finite() {
        return Err(format!("reward {reward} is not finite"));
    }
    let flag = |v: u8, what: &str| match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(format!("{what} flag is {v}, not 0 or 1")),
    };
    let terminated = flag(b[4], "terminated")?;
    let truncated = flag(b[5], "truncated")?;
    let count = usize::from(u16::from_le_bytes([b[6], b[7]]));
    if count > MAX_OBJECTS {
        return Err(format!("{count} objects (at most {MAX_OBJECTS})"));
    }
    let expected = OBS_HEADER + count * OBJECT_BYTES + size.rgb_len();
    if b.len() != expected {
        return Err(format!(
            "observation of {} bytes, {expected} expected for {count} objects and a {}x{} frame",
            b.len(),
            size.width,
            size.height
        ));
    }
    let mut objects = Vec::with_capacity(count);
    for chunk in b[OBS_HEADER..OBS_HEADER + count * OBJECT_BYTES].chunks_exact(OBJECT_BYTES) {
        let type_id = chunk[0];
        if usize::from(type_id) >= num_types {
            return Err(format!("object type {type_id}, but {num_types} types were declared"));
        }
        let f = |i: usize| f32::from_le_bytes(chunk[1 + 4 * i..5 + 4 * i].try_into().expect("4 bytes"));
        let (x0, y0, x1, y1) = (f(0), f(1), f(2), f(3));
        let (w, h) = (size.width as f32, size.height as f32);
        let inside =
            |lo: f32, hi: f32, max: f32| lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= max;
        if !inside(x0, x1, w) || !inside(y0, y1, h) {
            return Err(format!(
                "object box [{x0}, {y0}, {x1}, {y1}] is not inside the {w}x{h} frame"
            ));
        }
        objects.push(GoldObject::new(type_id, BBox { x0, y0, x1, y1 }));
    }
    Ok(Observation {
        reward,
        terminated,
        truncated,
        objects,
        frame: b[OBS_HEADER + count * OBJECT_BYTES..].to_vec(),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const SIZE: FrameSize = FrameSize { width: 16, height: 16 };

    /// An observation body as a server writes it.
    pub(crate) fn observation(reward: f32, flags: [u8; 2], objects: &[(u8, [f32; 4])], size: FrameSize) -> Vec<u8> {
        let mut b = vec![OBSERVATION];
        b.extend_from_slice(&reward.to_le_bytes());
        b.extend_from_slice(&flags);
        b.extend_from_slice(&(objects.len() as u16).to_le_bytes());
        for (t, bbox) in objects {
            b.push(*t);
            for v in bbox {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        b.extend(std::iter::repeat_n(7u8, size.rgb_len()));
        b
    }

    #[test]
    fn a_well_formed_observation_decodes() {
        let body = observation(1.5, [0, 1], &[(1, [2.0, 3.0, 6.0, 5.0])], SIZE);
        let Reply::Observation(o) = decode_reply(&body, SIZE, 2).unwrap() else {
            panic!("not an observation")
        };
        assert_eq!((o.reward, o.terminated, o.truncated), (1.5, false, true));
        assert_eq!(o.objects.len(), 1);
        assert_eq!(o.objects[0].center, [4.0, 4.0]);
        assert_eq!(o.frame.len(), SIZE.rgb_len());
    }

    #[test]
    fn every_bad_field_is_refused_with_its_name() {
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (observation(f32::NAN, [0, 0], &[], SIZE), "not finite"),
            (observation(0.0, [2, 0], &[], SIZE), "terminated flag"),
            (
                observation(0.0, [0, 0], &[(5, [0.0, 0.0, 1.0, 1.0])], SIZE),
                "object type 5",
            ),
            (
                observation(0.0, [0, 0], &[(0, [0.0, 0.0, 17.0, 1.0])], SIZE),
                "not inside",
            ),
            (
                observation(0.0, [0, 0], &[(0, [3.0, 0.0, 1.0, 1.0])], SIZE),
                "not inside",
            ),
            (
                observation(0.0, [0, 0], &[(0, [f32::INFINITY, 0.0, 1.0, 1.0])], SIZE),
                "not inside",
            ),
            (vec![9], "unknown message kind"),
            (vec![], "empty"),
            (vec![OBSERVATION, 0, 0], "shorter than its header"),
        ];
        for (body, needle) in cases {
            let e = decode_reply(&body, SIZE, 2).unwrap_err();
            assert!(e.contains(needle), "{e:?} should contain {needle:?}");
        }
        let mut short = observation(0.0, [0, 0], &[], SIZE);
        short.pop();
        assert!(decode_reply(&short, SIZE, 2).unwrap_err().contains("expected"));
        let mut lying = observation(0.0, [0, 0], &[], SIZE);
        lying[7] = 3; // claims three objects it does not carry
        assert!(decode_reply(&lying, SIZE, 2).unwrap_err().contains("3 objects"));
    }

    #[test]
    fn hello_fields_are_bounded() {
        let hello = |json: &str| {
            let mut b = vec![HELLO];
            b.extend_from_slice(json.as_bytes());
            match decode_reply(&b, SIZE, 0) {
                Ok(Reply::Hello(h)) => h.validate(SIZE),
                Ok(other) => panic!("{other:?}"),
                Err(e) => Err(e),
            }
        };
        let ok = r#"{"protocol":1,"action_names":["a","b"],"type_names":["p"],"agent_type":0,"width":16,"height":16}"#;
        assert_eq!(hello(ok), Ok(()));
        for (json, needle) in [
            (ok.replace(r#""protocol":1"#, r#""protocol":2"#), "protocol 2"),
            (ok.replace(r#"["a","b"]"#, "[]"), "0 actions"),
            (ok.replace(r#""agent_type":0"#, r#""agent_type":3"#), "agent type 3"),
            (ok.replace(r#""width":16"#, r#""width":32"#), "32x16 announced"),
            (ok.replace(r#"["p"]"#, r#"["p\n"]"#), "bad action or type name"),
            (ok.replace('}', r#","extra":1}"#), "malformed hello"),
        ] {
            let e = hello(&json).unwrap_err();
            assert!(e.contains(needle), "{e:?} should contain {needle:?}");
        }
    }

    #[test]
    fn requests_carry_their_length() {
        assert_eq!(Request::Step(3).encode(), [5, 0, 0, 0, STEP, 3, 0, 0, 0]);
        assert_eq!(Request::Close.encode(), [1, 0, 0, 0, CLOSE]);
        assert_eq!(Request::Reset(1).encode().len(), 4 + 9);
    }
}
