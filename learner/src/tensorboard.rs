//! TensorBoard event files, written without TensorFlow, so `tensorboard --logdir runs/` plots
//! orla's scalars.
//!
//! An event file is a sequence of TFRecord records: `u64` LE data length, `u32` LE masked
//! CRC-32C of those 8 bytes, the data, `u32` LE masked CRC-32C of the data. Each record holds one
//! serialized `tensorflow.Event` protobuf: the first sets `file_version = "brain.Event:2"`, every
//! later one a `Summary` of `simple_value` scalars. The few bytes of protobuf and CRC-32C this
//! takes live here; the strict reader ([`read_records`], [`read_scalars`]) lets tests and tools
//! check what was written.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, ErrorKind, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The `file_version` of the first event; version 2 tells TensorBoard not to purge data when a
/// step goes backwards.
const FILE_VERSION: &str = "brain.Event:2";

/// Bytes of a record besides its data: length, length CRC, data CRC.
const RECORD_OVERHEAD: u64 = 8 + 4 + 4;

/// What can go wrong writing or reading an event file.
#[derive(Debug, thiserror::Error)]
pub enum TensorboardError {
    /// Creating, writing or flushing the event file.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// The bytes end inside a record.
    #[error("record at byte {offset} is truncated: it needs {needed} bytes, {available} are left")]
    Truncated {
        /// Where the record starts.
        offset: u64,
        /// How many bytes the record needs from `offset` (the 12-byte header while its length is
        /// unknown).
        needed: u64,
        /// How many bytes there are from `offset`.
        available: u64,
    },
    /// The length of a record does not match its CRC.
    #[error("record at byte {offset}: length CRC mismatch (stored {stored:#010x}, computed {computed:#010x})")]
    LengthCrc {
        /// Where the record starts.
        offset: u64,
        /// The masked CRC in the file.
        stored: u32,
        /// The masked CRC of the length bytes.
        computed: u32,
    },
    /// The data of a record does not match its CRC.
    #[error("record at byte {offset}: data CRC mismatch (stored {stored:#010x}, computed {computed:#010x})")]
    DataCrc {
        /// Where the record starts.
        offset: u64,
        /// The masked CRC in the file.
        stored: u32,
        /// The masked CRC of the data.
        computed: u32,
    },
    /// A record's data is not a well-formed `Event` protobuf.
    #[error("record {record}: malformed Event protobuf: {reason}")]
    Protobuf {
        /// The record's index in the file, from 0.
        record: usize,
        /// What is wrong.
        reason: &'static str,
    },
}

/// One scalar read back from an event file.
#[derive(Debug, Clone, PartialEq)]
pub struct Scalar {
    /// The event's step.
    pub step: i64,
    /// The event's wall time, seconds since the Unix epoch.
    pub wall_time: f64,
    /// The value's tag.
    pub tag: String,
    /// The value.
    pub value: f32,
}

/// Writes `events.out.tfevents.<secs>.<host>.<pid>.orla` in a folder (TFRecord framing).
///
/// Writes are buffered: call [`EventWriter::flush`] for TensorBoard to see them and to learn of
/// errors; dropping the writer flushes too but ignores errors.
#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Create `dir` if need be and a new event file in it, and write its first event:
    /// `file_version = "brain.Event:2"` at the current wall time.
    ///
    /// Never overwrites a file: if the name is taken (another writer of this process in the same
    /// second), a counter is added before `.orla`.
    pub fn create(dir: &Path) -> Result<Self, TensorboardError> {
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let stem = format!("events.out.tfevents.{secs}.{}.{}", host_name(), std::process::id());
        let mut attempt = 0u32;
        let (path, file) = loop {
            let name = match attempt {
                0 => format!("{stem}.orla"),
                n => format!("{stem}.{n}.orla"),
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (path, file),
                Err(e) if e.kind() == ErrorKind::AlreadyExists && attempt < 1000 => attempt += 1,
                Err(source) => return Err(TensorboardError::Io { path, source }),
            }
        };
        let mut writer = Self {
            path,
            out: BufWriter::new(file),
        };
        writer.write_event(&encode_event(wall_time_now(), 0, What::FileVersion(FILE_VERSION)))?;
        Ok(writer)
    }

    /// Write one event at `step` and `wall_time` (seconds since the Unix epoch, see
    /// [`wall_time_now`]) whose summary holds one `simple_value` per `(tag, value)` pair, in order.
    ///
    /// Values are stored as `f32`, as TensorBoard does (out-of-range values become infinite).
    /// An empty `values` still writes an event, with an empty summary.
    pub fn scalars(&mut self, step: i64, wall_time: f64, values: &[(&str, f64)]) -> Result<(), TensorboardError> {
        self.write_event(&encode_event(wall_time, step, What::Scalars(values)))
    }

    /// Push buffered events to the file.
    pub fn flush(&mut self) -> Result<(), TensorboardError> {
        self.out.flush().map_err(io_err(&self.path))
    }

    /// The event file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_event(&mut self, data: &[u8]) -> Result<(), TensorboardError> {
        self.out.write_all(&frame_record(data)).map_err(io_err(&self.path))
    }
}

/// The current wall time in seconds since the Unix epoch, as event files store it.
pub fn wall_time_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Every record of an event file, in order, each checked against both its CRCs.
///
/// Empty bytes hold no records; bytes that end inside a record are refused.
pub fn read_records(bytes: &[u8]) -> Result<Vec<Vec<u8>>, TensorboardError> {
    let mut records = Vec::new();
    let mut pos = 0usize;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        let offset = pos as u64;
        let truncated = |needed: u64| TensorboardError::Truncated {
            offset,
            needed,
            available: rest.len() as u64,
        };
        let (Some(len_bytes), Some(len_crc)) = (rest.get(..8), rest.get(8..12)) else {
            return Err(truncated(12));
        };
        let stored = le_u32(len_crc);
        let computed = masked_crc32c(len_bytes);
        if stored != computed {
            return Err(TensorboardError::LengthCrc {
                offset,
                stored,
                computed,
            });
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        let needed = len.saturating_add(RECORD_OVERHEAD);
        let record_end = usize::try_from(needed).ok().filter(|&n| n <= rest.len());
        let Some(record_end) = record_end else {
            return Err(truncated(needed));
        };
        let data = &rest[12..record_end - 4];
        let stored = le_u32(&rest[record_end - 4..record_end]);
        let computed = masked_crc32c(data);
        if stored != computed {
            return Err(TensorboardError::DataCrc {
                offset,
                stored,
                computed,
            });
        }
        records.push(data.to_vec());
        pos += record_end;
    }
    Ok(records)
}

/// The scalars of an event file: one per `Summary.Value` holding a `simple_value`, in file order,
/// with its event's step and wall time. Other events and values (file version, tensors, images)
/// are skipped; unknown protobuf fields are ignored.
pub fn read_scalars(bytes: &[u8]) -> Result<Vec<Scalar>, TensorboardError> {
    let mut scalars = Vec::new();
    for (record, data) in read_records(bytes)?.iter().enumerate() {
        let event = decode_event(data).map_err(|reason| TensorboardError::Protobuf { record, reason })?;
        for (tag, value) in event.summary.into_iter().flatten() {
            if let Some(value) = value {
                scalars.push(Scalar {
                    step: event.step,
                    wall_time: event.wall_time,
                    tag,
                    value,
                });
            }
        }
    }
    Ok(scalars)
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> TensorboardError + '_ {
    move |source| TensorboardError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// This machine's name, for the file name as TensorFlow writes it; `localhost` if unknown.
fn host_name() -> String {
    let name = fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_default();
    let name: String = name
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() {
        "localhost".to_owned()
    } else {
        name
    }
}

fn le_u32(bytes: &[u8]) -> u32 {
    u32::from_le_bytes(bytes.try_into().expect("4 bytes"))
}

// ---- TFRecord framing and CRC-32C ----

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), one table entry per byte value.
const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

fn crc32c(data: &[u8]) -> u32 {
    !data.iter().fold(!0u32, |crc, &b| {
        (crc >> 8) ^ CRC32C_TABLE[((crc ^ u32::from(b)) & 0xFF) as usize]
    })
}

/// The CRC as TFRecord stores it: rotated right by 15 bits plus a constant.
fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xA282_EAD8)
}

fn frame_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut record = Vec::with_capacity(data.len() + RECORD_OVERHEAD as usize);
    record.extend_from_slice(&len);
    record.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    record.extend_from_slice(data);
    record.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    record
}

// ---- Protobuf: the fields of Event, Summary and Summary.Value this module uses ----
//
// Event:         wall_time = 1 (double), step = 2 (int64), oneof what { file_version = 3 (string),
//                graph_def = 4, summary = 5 (Summary), log_message = 6, session_log = 7,
//                tagged_run_metadata = 8, meta_graph_def = 9 }, source_metadata = 10.
// Summary:       value = 1 (repeated Value).
// Summary.Value: tag = 1 (string), oneof value { simple_value = 2 (float),
//                obsolete_old_style_histogram = 3, image = 4, histo = 5, audio = 6, tensor = 8 },
//                node_name = 7, metadata = 9.

const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

/// What an event carries besides its time and step.
enum What<'a> {
    FileVersion(&'a str),
    Scalars(&'a [(&'a str, f64)]),
}

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(buf, (u64::from(field) << 3) | u64::from(wire));
}

fn put_len(buf: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(buf, field, WIRE_LEN);
    put_varint(buf, bytes.len() as u64);
    buf.extend_from_slice(bytes);
}

/// A serialized `Event`, byte for byte as proto3 writes it (zero scalars and empty strings
/// outside a oneof are left out).
fn encode_event(wall_time: f64, step: i64, what: What<'_>) -> Vec<u8> {
    let mut event = Vec::new();
    if wall_time.to_bits() != 0 {
        put_key(&mut event, 1, WIRE_FIXED64);
        event.extend_from_slice(&wall_time.to_le_bytes());
    }
    if step != 0 {
        put_key(&mut event, 2, WIRE_VARINT);
        put_varint(&mut event, step as u64);
    }
    match what {
        What::FileVersion(version) => put_len(&mut event, 3, version.as_bytes()),
        What::Scalars(values) => {
            let mut summary = Vec::new();
            let mut value = Vec::new();
            for &(tag, v) in values {
                value.clear();
                if !tag.is_empty() {
                    put_len(&mut value, 1, tag.as_bytes());
                }
                put_key(&mut value, 2, WIRE_FIXED32);
                value.extend_from_slice(&(v as f32).to_le_bytes());
                put_len(&mut summary, 1, &value);
            }
            put_len(&mut event, 5, &summary);
        }
    }
    event
}

/// One field of a protobuf message, its payload still undecoded.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Len(&'a [u8]),
    Fixed32([u8; 4]),
}

/// Reads the fields of one protobuf message in turn; refuses truncated or malformed bytes.
struct FieldReader<'a> {
    buf: &'a [u8],
}

impl<'a> FieldReader<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], &'static str> {
        if n > self.buf.len() {
            return Err(what);
        }
        let (head, tail) = self.buf.split_at(n);
        self.buf = tail;
        Ok(head)
    }

    fn varint(&mut self) -> Result<u64, &'static str> {
        let mut v = 0u64;
        for i in 0..10 {
            let &[b, ..] = self.buf else {
                return Err("varint runs past the end");
            };
            self.buf = &self.buf[1..];
            if i == 9 && b > 1 {
                return Err("varint overflows 64 bits");
            }
            v |= u64::from(b & 0x7F) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint overflows 64 bits")
    }

    /// The next field as `(number, payload)`, `None` at the end of the message.
    fn next_field(&mut self) -> Result<Option<(u64, Field<'a>)>, &'static str> {
        if self.buf.is_empty() {
            return Ok(None);
        }
        let key = self.varint()?;
        let number = key >> 3;
        if number == 0 || number > (1 << 29) - 1 {
            return Err("field number out of range");
        }
        let field = match (key & 7) as u8 {
            WIRE_VARINT => Field::Varint(self.varint()?),
            WIRE_FIXED64 => {
                let bytes = self.take(8, "fixed64 field runs past the end")?;
                Field::Fixed64(bytes.try_into().expect("8 bytes"))
            }
            WIRE_LEN => {
                let len = self.varint()?;
                let len = usize::try_from(len).map_err(|_| "length-delimited field runs past the end")?;
                Field::Len(self.take(len, "length-delimited field runs past the end")?)
            }
            WIRE_FIXED32 => {
                let bytes = self.take(4, "fixed32 field runs past the end")?;
                Field::Fixed32(bytes.try_into().expect("4 bytes"))
            }
            3 | 4 => return Err("group wire types are not supported"),
            _ => return Err("invalid wire type"),
        };
        Ok(Some((number, field)))
    }
}

/// The parts of an `Event` this module reads.
#[derive(Debug, Default, PartialEq)]
struct DecodedEvent {
    wall_time: f64,
    step: i64,
    file_version: Option<String>,
    /// `(tag, simple_value)` per `Summary.Value` if the event holds a summary; values whose
    /// oneof holds something else have no `simple_value`.
    summary: Option<Vec<(String, Option<f32>)>>,
}

/// Decode an `Event` with protobuf's rules: the last scalar wins, repeated sub-messages merge, a
/// later member of a oneof clears the earlier ones, unknown fields (or known ones with another
/// wire type) are skipped.
fn decode_event(bytes: &[u8]) -> Result<DecodedEvent, &'static str> {
    let mut event = DecodedEvent::default();
    let mut fields = FieldReader::new(bytes);
    while let Some((number, field)) = fields.next_field()? {
        match (number, field) {
            (1, Field::Fixed64(b)) => event.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(v)) => event.step = v as i64,
            (3, Field::Len(b)) => {
                let version = std::str::from_utf8(b).map_err(|_| "file_version is not UTF-8")?;
                event.file_version = Some(version.to_owned());
                event.summary = None;
            }
            (5, Field::Len(b)) => {
                event.file_version = None;
                decode_summary(b, event.summary.get_or_insert_with(Vec::new))?;
            }
            (4 | 6..=9, Field::Len(_)) => {
                event.file_version = None;
                event.summary = None;
            }
            _ => {}
        }
    }
    Ok(event)
}

fn decode_summary(bytes: &[u8], values: &mut Vec<(String, Option<f32>)>) -> Result<(), &'static str> {
    let mut fields = FieldReader::new(bytes);
    while let Some((number, field)) = fields.next_field()? {
        if let (1, Field::Len(b)) = (number, field) {
            values.push(decode_value(b)?);
        }
    }
    Ok(())
}

fn decode_value(bytes: &[u8]) -> Result<(String, Option<f32>), &'static str> {
    let (mut tag, mut simple_value) = (String::new(), None);
    let mut fields = FieldReader::new(bytes);
    while let Some((number, field)) = fields.next_field()? {
        match (number, field) {
            (1, Field::Len(b)) => tag = std::str::from_utf8(b).map_err(|_| "tag is not UTF-8")?.to_owned(),
            (2, Field::Fixed32(b)) => simple_value = Some(f32::from_le_bytes(b)),
            (3..=6 | 8, Field::Len(_)) => simple_value = None,
            _ => {}
        }
    }
    Ok((tag, simple_value))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(name: &str) -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static COUNTER: AtomicU32 = AtomicU32::new(0);
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let nanos = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos());
            let dir = std::env::temp_dir().join(format!("orla-tb-{name}-{}-{nanos}-{n}", std::process::id()));
            Self(dir)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    /// Records framed by TensorBoard's own Python writer (`RecordWriter` over
    /// `event_pb2.Event(...).SerializeToString()`, tensorboard 2.22):
    /// `Event(wall_time=1700000000.25, file_version="brain.Event:2")`,
    /// `Event(wall_time=1700000001.5, step=42, summary=[loss=0.5, eval/score=0.0])`,
    /// `Event(wall_time=2.0, step=-3, summary=[""=-1.25])`.
    const GOLDEN: [&str; 3] = [
        "1800000000000000a37f4b220900001040fc54d9411a0d627261696e2e4576656e743a32338d2fe9",
        "2d000000000000003c418afb0900006040fc54d941102a2a200a0b0a046c6f7373150000003f0a110a0a6576616c2f73636f72\
         651500000000b102a4db",
        "1d00000000000000602fdf2309000000000000004010fdffffffffffffffff012a070a05150000a0bfa8e00625",
    ];

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn masked_crc32c_known_values() {
        // From tensorboard.compat.tensorflow_stub.pywrap_tensorflow.masked_crc32c.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
        assert_eq!(masked_crc32c(b""), 0xA282_EAD8);
        assert_eq!(masked_crc32c(&[0u8; 8]), 0x0798_0329);
    }

    #[test]
    fn encoding_matches_tensorboard_byte_for_byte() {
        let ours = [
            frame_record(&encode_event(1_700_000_000.25, 0, What::FileVersion(FILE_VERSION))),
            frame_record(&encode_event(
                1_700_000_001.5,
                42,
                What::Scalars(&[("loss", 0.5), ("eval/score", 0.0)]),
            )),
            frame_record(&encode_event(2.0, -3, What::Scalars(&[("", -1.25)]))),
        ];
        for (ours, golden) in ours.iter().zip(GOLDEN) {
            assert_eq!(ours, &hex(golden));
        }
    }

    #[test]
    fn reads_tensorboard_written_records() {
        let bytes: Vec<u8> = GOLDEN.iter().flat_map(|g| hex(g)).collect();
        let records = read_records(&bytes).unwrap();
        assert_eq!(records.len(), 3);
        let first = decode_event(&records[0]).unwrap();
        assert_eq!(first.file_version.as_deref(), Some(FILE_VERSION));
        assert_eq!(first.wall_time, 1_700_000_000.25);
        assert_eq!(first.summary, None);
        let scalars = read_scalars(&bytes).unwrap();
        let expect = [
            (42, 1_700_000_001.5, "loss", 0.5),
            (42, 1_700_000_001.5, "eval/score", 0.0),
            (-3, 2.0, "", -1.25),
        ];
        assert_eq!(scalars.len(), expect.len());
        for (s, (step, wall_time, tag, value)) in scalars.iter().zip(expect) {
            assert_eq!(
                (s.step, s.wall_time, s.tag.as_str(), s.value),
                (step, wall_time, tag, value)
            );
        }
    }

    #[test]
    fn writes_and_reads_back_exactly() {
        let dir = TempDir::new("roundtrip");
        let before = wall_time_now();
        let mut writer = EventWriter::create(&dir.0).unwrap();
        let name = writer.path().file_name().unwrap().to_str().unwrap().to_owned();
        assert!(
            name.starts_with("events.out.tfevents.") && name.ends_with(".orla"),
            "{name}"
        );
        assert!(name.contains(&format!(".{}.", std::process::id())), "{name}");
        assert_eq!(writer.path().parent(), Some(dir.0.as_path()));

        type Event<'a> = (i64, f64, &'a [(&'a str, f64)]);
        let events: [Event<'_>; 4] = [
            (0, 1_700_000_000.5, &[("train/loss", 1.25), ("train/epsilon", 1.0)]),
            (
                1000,
                1_700_000_010.75,
                &[("train/loss", 0.125), ("eval/score", -3.5), ("ünïcode tag", 0.0)],
            ),
            (i64::MAX, 1_700_000_020.0, &[("train/loss", 1e-3)]),
            (-7, 0.0, &[("neg", f64::MAX)]),
        ];
        for (step, wall_time, values) in events {
            writer.scalars(step, wall_time, values).unwrap();
        }
        writer.flush().unwrap();
        let bytes = fs::read(writer.path()).unwrap();

        let records = read_records(&bytes).unwrap();
        assert_eq!(records.len(), 1 + events.len());
        let first = decode_event(&records[0]).unwrap();
        assert_eq!(first.file_version.as_deref(), Some("brain.Event:2"));
        assert_eq!(first.step, 0);
        assert!(first.wall_time >= before && first.wall_time <= wall_time_now());

        let scalars = read_scalars(&bytes).unwrap();
        let expect: Vec<Scalar> = events
            .iter()
            .flat_map(|&(step, wall_time, values)| {
                values.iter().map(move |&(tag, v)| Scalar {
                    step,
                    wall_time,
                    tag: tag.to_owned(),
                    value: v as f32,
                })
            })
            .collect();
        assert_eq!(scalars, expect);
        assert_eq!(scalars.last().unwrap().value, f32::INFINITY);
    }

    #[test]
    fn two_writers_in_one_second_get_distinct_files() {
        let dir = TempDir::new("distinct");
        let a = EventWriter::create(&dir.0).unwrap();
        let b = EventWriter::create(&dir.0).unwrap();
        assert_ne!(a.path(), b.path());
        assert!(b.path().to_str().unwrap().ends_with(".orla"));
    }

    #[test]
    fn empty_values_still_write_a_valid_event() {
        let dir = TempDir::new("empty");
        let mut writer = EventWriter::create(&dir.0).unwrap();
        writer.scalars(5, 12.5, &[]).unwrap();
        writer.flush().unwrap();
        let bytes = fs::read(writer.path()).unwrap();
        let records = read_records(&bytes).unwrap();
        assert_eq!(records.len(), 2);
        let event = decode_event(&records[1]).unwrap();
        assert_eq!(
            event,
            DecodedEvent {
                wall_time: 12.5,
                step: 5,
                file_version: None,
                summary: Some(Vec::new()),
            }
        );
        assert!(read_scalars(&bytes).unwrap().is_empty());
    }

    #[test]
    fn flipped_data_byte_is_refused() {
        let mut bytes = frame_record(&encode_event(1.0, 3, What::Scalars(&[("a", 2.0)])));
        for i in 12..bytes.len() {
            bytes[i] ^= 0x10;
            assert!(
                matches!(read_records(&bytes), Err(TensorboardError::DataCrc { offset: 0, .. })),
                "byte {i}"
            );
            bytes[i] ^= 0x10;
        }
        assert!(read_records(&bytes).is_ok());
    }

    #[test]
    fn flipped_length_byte_is_refused() {
        let one = frame_record(&encode_event(1.0, 3, What::Scalars(&[("a", 2.0)])));
        let mut bytes = [one.clone(), one.clone()].concat();
        let second = one.len();
        for i in 0..12 {
            bytes[second + i] ^= 0x01;
            match read_records(&bytes) {
                Err(TensorboardError::LengthCrc { offset, .. }) => assert_eq!(offset, second as u64),
                other => panic!("byte {i}: {other:?}"),
            }
            bytes[second + i] ^= 0x01;
        }
    }

    #[test]
    fn truncated_file_is_refused() {
        let dir = TempDir::new("truncated");
        let mut writer = EventWriter::create(&dir.0).unwrap();
        writer.scalars(1, 2.0, &[("x", 1.0)]).unwrap();
        writer.scalars(2, 3.0, &[("x", 2.0), ("y", 3.0)]).unwrap();
        writer.flush().unwrap();
        let bytes = fs::read(writer.path()).unwrap();

        let mut boundaries = vec![0];
        for record in read_records(&bytes).unwrap() {
            boundaries.push(boundaries.last().unwrap() + record.len() + RECORD_OVERHEAD as usize);
        }
        assert_eq!(*boundaries.last().unwrap(), bytes.len());
        for cut in 0..bytes.len() {
            let result = read_records(&bytes[..cut]);
            match boundaries.iter().rposition(|&b| b <= cut) {
                Some(k) if boundaries[k] == cut => assert_eq!(result.unwrap().len(), k),
                Some(k) => match result {
                    Err(TensorboardError::Truncated { offset, available, .. }) => {
                        assert_eq!(offset, boundaries[k] as u64);
                        assert_eq!(available, (cut - boundaries[k]) as u64);
                    }
                    other => panic!("cut at {cut}: {other:?}"),
                },
                None => unreachable!(),
            }
            assert!(read_scalars(&bytes[..cut]).is_ok() == boundaries.contains(&cut));
        }
    }

    #[test]
    fn huge_length_is_truncated_not_a_panic() {
        let len = u64::MAX.to_le_bytes();
        let bytes = [&len[..], &masked_crc32c(&len).to_le_bytes()[..], b"abc"].concat();
        assert!(matches!(
            read_records(&bytes),
            Err(TensorboardError::Truncated {
                needed: u64::MAX,
                available: 15,
                ..
            })
        ));
    }

    #[test]
    fn unknown_fields_are_skipped() {
        let mut value = Vec::new();
        put_key(&mut value, 7, WIRE_LEN); // node_name
        put_varint(&mut value, 2);
        value.extend_from_slice(b"nn");
        put_len(&mut value, 1, b"tag");
        put_key(&mut value, 2, WIRE_FIXED32);
        value.extend_from_slice(&4.5f32.to_le_bytes());
        put_len(&mut value, 9, &[0x0A, 0x00]); // metadata
        put_key(&mut value, 1000, WIRE_FIXED64);
        value.extend_from_slice(&[0; 8]);
        let mut other = Vec::new();
        put_len(&mut other, 1, b"tensor-valued");
        put_len(&mut other, 8, &[]); // tensor: not a simple_value
        let mut summary = Vec::new();
        put_len(&mut summary, 1, &value);
        put_len(&mut summary, 1, &other);
        put_key(&mut summary, 3, WIRE_VARINT);
        put_varint(&mut summary, 99);
        let mut event = Vec::new();
        put_key(&mut event, 2, WIRE_VARINT);
        put_varint(&mut event, 17);
        put_key(&mut event, 1, WIRE_FIXED64);
        event.extend_from_slice(&9.0f64.to_le_bytes());
        put_key(&mut event, 15, WIRE_FIXED32);
        event.extend_from_slice(&[1, 2, 3, 4]);
        put_key(&mut event, 1, WIRE_VARINT); // wall_time with the wrong wire type: unknown
        put_varint(&mut event, 5);
        put_len(&mut event, 5, &summary);
        put_len(&mut event, 10, b"source metadata");

        let scalars = read_scalars(&frame_record(&event)).unwrap();
        assert_eq!(
            scalars,
            vec![Scalar {
                step: 17,
                wall_time: 9.0,
                tag: "tag".to_owned(),
                value: 4.5,
            }]
        );
    }

    #[test]
    fn repeated_summaries_merge_and_later_oneof_members_win() {
        let one = encode_event(1.0, 1, What::Scalars(&[("a", 1.0)]));
        let two = encode_event(2.0, 2, What::Scalars(&[("b", 2.0)]));
        // Concatenated messages merge: the later time and step, both summaries' values.
        let merged = decode_event(&[one.clone(), two].concat()).unwrap();
        assert_eq!((merged.wall_time, merged.step), (2.0, 2));
        assert_eq!(
            merged.summary,
            Some(vec![("a".to_owned(), Some(1.0)), ("b".to_owned(), Some(2.0))])
        );
        // A file_version after the summary replaces it.
        let mut replaced = one;
        put_len(&mut replaced, 3, FILE_VERSION.as_bytes());
        let replaced = decode_event(&replaced).unwrap();
        assert_eq!(replaced.summary, None);
        assert_eq!(replaced.file_version.as_deref(), Some(FILE_VERSION));
    }

    #[test]
    fn malformed_protobuf_is_refused() {
        let cases: [(&[u8], &str); 8] = [
            (&[0x09, 1, 2, 3], "fixed64 field runs past the end"),
            (&[0x10], "varint runs past the end"),
            (&[0x10, 0xFF], "varint runs past the end"),
            (
                &[0x10, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x02],
                "varint overflows 64 bits",
            ),
            (&[0x2A, 0x05, 0x0A], "length-delimited field runs past the end"),
            (&[0x2A, 0x03, 0x0A, 0x01, 0x15], "fixed32 field runs past the end"),
            (&[0x0B], "group wire types are not supported"),
            (&[0x00, 0x00], "field number out of range"),
        ];
        for (data, reason) in cases {
            let bytes = [
                frame_record(&encode_event(0.0, 0, What::Scalars(&[]))),
                frame_record(data),
            ]
            .concat();
            match read_scalars(&bytes) {
                Err(TensorboardError::Protobuf { record: 1, reason: r }) => assert_eq!(r, reason, "{data:?}"),
                other => panic!("{data:?}: {other:?}"),
            }
        }
        let bad_tag = [0x2A, 0x05, 0x0A, 0x03, 0x0A, 0x01, 0xFF];
        assert!(matches!(
            read_scalars(&frame_record(&bad_tag)),
            Err(TensorboardError::Protobuf {
                reason: "tag is not UTF-8",
                ..
            })
        ));
    }

    #[test]
    fn random_bytes_never_panic() {
        // A small xorshift stream: random record data with valid CRCs, then random whole files.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let valid = frame_record(&encode_event(3.0, 4, What::Scalars(&[("t", 1.0), ("u", 2.0)])));
        for _ in 0..2000 {
            let len = (next() % 40) as usize;
            let mut data: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let _ = read_scalars(&frame_record(&data));
            // Mutate one byte of a valid event's data, keeping the CRCs right.
            data = valid[12..valid.len() - 4].to_vec();
            let i = (next() as usize) % data.len();
            data[i] = next() as u8;
            let _ = read_scalars(&frame_record(&data));
            let noise: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let _ = read_scalars(&noise);
        }
    }

    #[test]
    fn errors_display() {
        let e = TensorboardError::DataCrc {
            offset: 40,
            stored: 1,
            computed: 0xABCD,
        };
        assert_eq!(
            e.to_string(),
            "record at byte 40: data CRC mismatch (stored 0x00000001, computed 0x0000abcd)"
        );
        let e = EventWriter::create(Path::new("/dev/null/not-a-dir")).unwrap_err();
        assert!(matches!(e, TensorboardError::Io { .. }), "{e}");
        assert!(std::error::Error::source(&e).is_some());
    }
}
