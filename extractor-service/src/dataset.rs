//! Frames for training the extractor, collected with a random policy and kept on disk.
//!
//! Why this file exists: every later stage (experts, labels, detector, types, evaluation) reads the
//! same frames, and a user must be able to look at them, so they are collected once per domain and
//! stored in a plain, documented layout:
//!
//! ```text
//! <root>/dataset.json                 DatasetMeta: version, domain, frame size, instances
//! <root>/<slug>/train.frames          FrameFile: the training frames of one instance
//! <root>/<slug>/train.gold.jsonl      one line per frame: that frame's gold objects
//! <root>/<slug>/val.frames            the validation split (other episodes, other seeds)
//! <root>/<slug>/val.gold.jsonl
//! ```
//!
//! A `.frames` file is the 8-byte magic `ORLAFRM1`, then width, height and count as little-endian
//! `u32`, then `count · height · width · 3` bytes of RGB, row-major, frame after frame (no padding).
//! A gold line is a JSON array of `[type, cx, cy, x0, y0, x1, y1]` arrays in pixels. Gold objects
//! are never used to train anything: they are only read to measure what the extractor finds.
//!
//! `<slug>` is the instance's position in the domain's training suite, `i0`, `i1`, ... (the spec
//! string itself is in `dataset.json`).

use std::fs;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use orla_envs::{BBox, EnvSpec, Frame, FrameSize, GoldObject};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::ExtractorError;

/// The first bytes of a `.frames` file.
pub const FRAMES_MAGIC: &[u8; 8] = b"ORLAFRM1";
/// Version of `dataset.json`.
pub const DATASET_VERSION: u32 = 1;
/// The largest frame side a `.frames` file may declare (bounds the allocation on read).
pub const MAX_SIDE: u32 = 1024;

/// Frames of one size in memory, back to back, with their gold objects.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSet {
    /// The size of every frame.
    pub size: FrameSize,
    /// `len() · height · width · 3` bytes, RGB row-major.
    pub pixels: Vec<u8>,
    /// The gold objects of each frame (for measuring only).
    pub gold: Vec<Vec<GoldObject>>,
}

impl FrameSet {
    /// An empty set of frames of `size`.
    pub fn new(size: FrameSize) -> Self {
        Self {
            size,
            pixels: Vec::new(),
            gold: Vec::new(),
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.gold.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.gold.is_empty()
    }

    /// The pixels of frame `i`.
    pub fn frame(&self, i: usize) -> &[u8] {
        let n = self.size.rgb_len();
        &self.pixels[i * n..(i + 1) * n]
    }

    /// A set of one frame with no gold: what an actor sends the extractor for each frame it sees.
    pub fn single(frame: &Frame) -> Self {
        let mut set = Self::new(frame.size());
        set.push(frame, Vec::new());
        set
    }

    /// Append one frame and its gold objects.
    pub fn push(&mut self, frame: &Frame, gold: Vec<GoldObject>) {
        debug_assert_eq!(frame.size(), self.size);
        self.pixels.extend_from_slice(frame.data());
        self.gold.push(gold);
    }

    /// The set's frames `range`, as a new set.
    pub fn slice(&self, range: std::ops::Range<usize>) -> FrameSet {
        let n = self.size.rgb_len();
        FrameSet {
            size: self.size,
            pixels: self.pixels[range.start * n..range.end * n].to_vec(),
            gold: self.gold[range].to_vec(),
        }
    }

    /// Append every frame of `other` (which must have the same size).
    pub fn extend(&mut self, other: &FrameSet) -> Result<(), ExtractorError> {
        if other.size != self.size {
            return Err(ExtractorError::invalid(
                "frame size",
                format!(
                    "{}x{} frames cannot join a set of {}x{}",
                    other.size.width, other.size.height, self.size.width, self.size.height
                ),
            ));
        }
        self.pixels.extend_from_slice(&other.pixels);
        self.gold.extend(other.gold.iter().cloned());
        Ok(())
    }

    /// Write `<dir>/<split>.frames` and `<dir>/<split>.gold.jsonl`.
    pub fn save(&self, dir: &Path, split: &str) -> Result<(), ExtractorError> {
        fs::create_dir_all(dir).map_err(|e| ExtractorError::io(dir, e))?;
        let path = dir.join(format!("{split}.frames"));
        let file = fs::File::create(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let mut w = BufWriter::new(file);
        let mut write = |bytes: &[u8]| w.write_all(bytes).map_err(|e| ExtractorError::io(&path, e));
        write(FRAMES_MAGIC)?;
        write(&self.size.width.to_le_bytes())?;
        write(&self.size.height.to_le_bytes())?;
        write(&(self.len() as u32).to_le_bytes())?;
        write(&self.pixels)?;
        w.flush().map_err(|e| ExtractorError::io(&path, e))?;

        let path = dir.join(format!("{split}.gold.jsonl"));
        let file = fs::File::create(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let mut w = BufWriter::new(file);
        for objects in &self.gold {
            let rows: Vec<[f32; 7]> = objects
                .iter()
                .map(|o| {
                    let b = o.bbox;
                    [o.type_id as f32, o.center[0], o.center[1], b.x0, b.y0, b.x1, b.y1]
                })
                .collect();
            let line = serde_json::to_string(&rows).expect("numbers always serialise");
            writeln!(w, "{line}").map_err(|e| ExtractorError::io(&path, e))?;
        }
        w.flush().map_err(|e| ExtractorError::io(&path, e))
    }

    /// Read what [`FrameSet::save`] wrote, checking the header, the byte count and the gold lines.
    pub fn load(dir: &Path, split: &str) -> Result<FrameSet, ExtractorError> {
        let path = dir.join(format!("{split}.frames"));
        let file = fs::File::open(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let file_len = file.metadata().map_err(|e| ExtractorError::io(&path, e))?.len();
        let mut r = BufReader::new(file);
        let mut header = [0u8; 20];
        r.read_exact(&mut header)
            .map_err(|_| format_error(&path, "shorter than its 20-byte header"))?;
        if &header[..8] != FRAMES_MAGIC {
            return Err(format_error(&path, "does not start with ORLAFRM1 (not a frames file)"));
        }
        let word = |i: usize| u32::from_le_bytes(header[i..i + 4].try_into().expect("4 bytes"));
        let (width, height, count) = (word(8), word(12), word(16));
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(format_error(
                &path,
                format!("frame size {width}x{height} is not in 1..={MAX_SIDE}"),
            ));
        }
        let size = FrameSize { width, height };
        let expected = count as u64 * size.rgb_len() as u64;
        if file_len != 20 + expected {
            return Err(format_error(
                &path,
                format!("header says {count} frames of {width}x{height} ({expected} bytes) but the file holds {} bytes after the header", file_len.saturating_sub(20)),
            ));
        }
        let mut pixels = vec![0u8; expected as usize];
        r.read_exact(&mut pixels).map_err(|e| ExtractorError::io(&path, e))?;

        let path = dir.join(format!("{split}.gold.jsonl"));
        let file = fs::File::open(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let mut gold = Vec::with_capacity(count as usize);
        for (n, line) in BufReader::new(file).lines().enumerate() {
            let line = line.map_err(|e| ExtractorError::io(&path, e))?;
            let rows: Vec<[f32; 7]> =
                serde_json::from_str(&line).map_err(|e| format_error(&path, format!("line {}: {e}", n + 1)))?;
            let objects = rows
                .into_iter()
                .map(|[t, cx, cy, x0, y0, x1, y1]| {
                    if !(0.0..=255.0).contains(&t) || t.fract() != 0.0 {
                        return Err(format_error(
                            &path,
                            format!("line {}: type {t} is not an integer in 0..=255", n + 1),
                        ));
                    }
                    Ok(GoldObject {
                        type_id: t as u8,
                        center: [cx, cy],
                        bbox: BBox { x0, y0, x1, y1 },
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            gold.push(objects);
        }
        if gold.len() != count as usize {
            return Err(format_error(&path, format!("{} lines for {count} frames", gold.len())));
        }
        Ok(FrameSet { size, pixels, gold })
    }
}

fn format_error(path: &Path, what: impl Into<String>) -> ExtractorError {
    ExtractorError::Format {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// How many episodes to play per instance and split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CollectOptions {
    /// Training episodes per instance.
    pub train_episodes: u32,
    /// Validation episodes per instance.
    pub val_episodes: u32,
    /// At most this many frames per instance and split (long random episodes are cut).
    pub max_frames: usize,
    /// Seed of the episodes and of the random policy.
    pub seed: u64,
}

impl CollectOptions {
    /// The paper's Table 1 counts for a domain: 25 training and 10 validation episodes, and ten
    /// times as many for Pizza, whose episodes are short.
    pub fn paper_defaults(domain: orla_envs::Domain) -> Self {
        let (train_episodes, val_episodes) = match domain {
            orla_envs::Domain::Pizza => (250, 100),
            _ => (25, 10),
        };
        Self {
            train_episodes,
            val_episodes,
            max_frames: 25_000,
            seed: 4,
        }
    }
}

/// Play `episodes` random-policy episodes of `spec` and keep every frame (the first of each
/// episode included), up to `max_frames`.
pub fn collect_frames(spec: &EnvSpec, episodes: u32, max_frames: usize, seed: u64) -> Result<FrameSet, ExtractorError> {
    let mut env = orla_envs::make(spec).map_err(|e| ExtractorError::invalid("env spec", e.to_string()))?;
    let size = env.frame_size();
    let mut set = FrameSet::new(size);
    let mut frame = Frame::new(size);
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5EED_F0A1_u64);
    let actions = env.num_actions();
    let mut objects = Vec::new();
    'episodes: for episode in 0..episodes {
        env.reset(seed.wrapping_mul(1_000_003).wrapping_add(episode as u64))
            .map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
        loop {
            if set.len() >= max_frames {
                break 'episodes;
            }
            env.render(&mut frame);
            objects.clear();
            env.objects(&mut objects);
            set.push(&frame, objects.clone());
            let step = env
                .step(rng.random_range(0..actions))
                .map_err(|e| ExtractorError::invalid("env", e.to_string()))?;
            if step.done() {
                break;
            }
        }
    }
    Ok(set)
}

/// One instance's entry in `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceMeta {
    /// The directory under the dataset root (`i0`, `i1`, ...).
    pub slug: String,
    /// The instance's spec string.
    pub spec: String,
    /// Frames in the training split.
    pub train_frames: usize,
    /// Frames in the validation split.
    pub val_frames: usize,
    /// The most gold objects any of its frames holds (the expert's K).
    pub max_objects: usize,
}

/// `dataset.json`: what was collected, and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// [`DATASET_VERSION`].
    pub version: u32,
    /// The domain's name.
    pub domain: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// The options it was collected with.
    pub options: CollectOptions,
    /// One entry per training instance.
    pub instances: Vec<InstanceMeta>,
}

impl DatasetMeta {
    /// Read and check `<root>/dataset.json`.
    pub fn load(root: &Path) -> Result<DatasetMeta, ExtractorError> {
        let path = root.join("dataset.json");
        let text = fs::read_to_string(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let meta: DatasetMeta = serde_json::from_str(&text).map_err(|e| format_error(&path, e.to_string()))?;
        if meta.version != DATASET_VERSION {
            return Err(format_error(
                &path,
                format!("version {} (this build reads version {DATASET_VERSION})", meta.version),
            ));
        }
        Ok(meta)
    }

    /// The directory of instance `slug`.
    pub fn instance_dir(root: &Path, slug: &str) -> PathBuf {
        root.join(slug)
    }

    /// Find an instance by its slug, its index or its spec string.
    pub fn instance(&self, key: &str) -> Result<&InstanceMeta, ExtractorError> {
        self.instances
            .iter()
            .find(|i| i.slug == key || i.spec == key || key.parse::<usize>().is_ok_and(|n| format!("i{n}") == i.slug))
            .ok_or_else(|| {
                let known: Vec<String> = self
                    .instances
                    .iter()
                    .map(|i| format!("{} ({})", i.slug, i.spec))
                    .collect();
                ExtractorError::invalid(
                    "instance",
                    format!("`{key}` is not in the dataset (known: {})", known.join(", ")),
                )
            })
    }
}

/// Collect both splits of every training instance `specs` of the suite `name` into `root`, and
/// write `dataset.json` last (so a half-written dataset has none).
pub fn collect_suite(
    name: &str,
    specs: &[EnvSpec],
    root: &Path,
    options: CollectOptions,
    mut on_instance: impl FnMut(&InstanceMeta),
) -> Result<DatasetMeta, ExtractorError> {
    if specs.is_empty() {
        return Err(ExtractorError::invalid("instances", "no training instances to collect"));
    }
    let mut instances = Vec::new();
    let mut size = None;
    for (i, spec) in specs.iter().enumerate() {
        let slug = format!("i{i}");
        let dir = root.join(&slug);
        // Validation episodes use other seeds than training ones.
        let train = collect_frames(
            spec,
            options.train_episodes,
            options.max_frames,
            options.seed.wrapping_add(i as u64 * 7919),
        )?;
        let val = collect_frames(
            spec,
            options.val_episodes,
            options.max_frames,
            options.seed.wrapping_add(i as u64 * 7919).wrapping_add(1 << 32),
        )?;
        if *size.get_or_insert(train.size) != train.size {
            return Err(ExtractorError::invalid(
                "frame size",
                format!("instance {spec} renders another frame size than the first instance"),
            ));
        }
        train.save(&dir, "train")?;
        val.save(&dir, "val")?;
        let max_objects = train.gold.iter().chain(&val.gold).map(Vec::len).max().unwrap_or(0);
        let meta = InstanceMeta {
            slug,
            spec: spec.to_string(),
            train_frames: train.len(),
            val_frames: val.len(),
            max_objects,
        };
        on_instance(&meta);
        instances.push(meta);
    }
    let size = size.expect("at least one instance");
    let meta = DatasetMeta {
        version: DATASET_VERSION,
        domain: name.to_string(),
        width: size.width,
        height: size.height,
        options,
        instances,
    };
    let path = root.join("dataset.json");
    let text = serde_json::to_string_pretty(&meta).expect("plain data serialises");
    fs::write(&path, text).map_err(|e| ExtractorError::io(&path, e))?;
    Ok(meta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("orla-dataset-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn frames_round_trip_and_bad_files_are_named() {
        let spec = EnvSpec::parse("column-balls:balls=2").unwrap();
        let set = collect_frames(&spec, 2, 50, 1).unwrap();
        assert!(!set.is_empty() && set.len() <= 50, "{} frames", set.len());
        assert!(set.gold.iter().all(|g| g.len() == 3), "paddle + 2 balls");
        let dir = tmp("rt");
        set.save(&dir, "train").unwrap();
        let back = FrameSet::load(&dir, "train").unwrap();
        assert_eq!(back, set);

        // Truncated pixels: the error names the file and both byte counts.
        let path = dir.join("train.frames");
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let err = FrameSet::load(&dir, "train").unwrap_err().to_string();
        assert!(err.contains("train.frames") && err.contains("frames of 48x48"), "{err}");
        // Wrong magic.
        fs::write(&path, b"PNG.....................").unwrap();
        let err = FrameSet::load(&dir, "train").unwrap_err().to_string();
        assert!(err.contains("ORLAFRM1"), "{err}");
        // A gold line that is not JSON.
        fs::write(&path, &bytes).unwrap();
        let gold = dir.join("train.gold.jsonl");
        let mut text = fs::read_to_string(&gold).unwrap();
        text.push_str("not json\n");
        fs::write(&gold, text).unwrap();
        let err = FrameSet::load(&dir, "train").unwrap_err().to_string();
        assert!(
            err.contains("train.gold.jsonl") && err.contains(&format!("line {}", set.len() + 1)),
            "{err}"
        );
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn collect_suite_writes_meta_and_splits_use_other_seeds() {
        let dir = tmp("domain");
        let specs: Vec<EnvSpec> = ["column-balls:balls=1", "column-balls:balls=3"]
            .iter()
            .map(|s| EnvSpec::parse(s).unwrap())
            .collect();
        let options = CollectOptions {
            train_episodes: 1,
            val_episodes: 1,
            max_frames: 40,
            seed: 3,
        };
        let meta = collect_suite("column-balls", &specs, &dir, options, |_| {}).unwrap();
        let back = DatasetMeta::load(&dir).unwrap();
        assert_eq!(meta, back);
        assert_eq!(back.instances[1].max_objects, 4);
        assert_eq!(back.instance("1").unwrap().slug, "i1");
        assert!(back.instance("i7").unwrap_err().to_string().contains("i7"));
        let train = FrameSet::load(&dir.join("i0"), "train").unwrap();
        let val = FrameSet::load(&dir.join("i0"), "val").unwrap();
        assert_ne!(train.frame(0), val.frame(0), "validation episodes start elsewhere");
        let _ = fs::remove_dir_all(&dir);
    }
}
