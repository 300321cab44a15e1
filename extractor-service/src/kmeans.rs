//! Object types without labels: k-means over an appearance feature of each detection.
//!
//! Why this module exists: the detector finds *where* objects are but not *what* they are, and the
//! policy needs a type per object (paddle vs ball, green vs red ball). The paper clusters the
//! objects' appearance with k-means, k = the domain's number of types. In orla's domains a type is a
//! sprite: one fill colour and one box shape on a fixed background, so a five-number feature
//! separates them ([`appearance`]): the mean colour of the box's non-background pixels (red vs
//! green vs orange balls, white paddle) and the box's width and height / 8 (paddle 8×2 vs ball 4×4).
//!
//! [`KMeans::fit`] is Lloyd's algorithm with k-means++ seeding from a seeded `StdRng`, restarted
//! [`RESTARTS`] times, keeping the lowest inertia (sum of squared distances to the nearest centre):
//! a pure function of the points, k and the seed. The fitted model is saved as `types.json`.

use std::path::Path;

use orla_envs::FrameSize;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::ExtractorError;
use crate::types::{dominant_color, Detection};

/// Result of this module.
pub type Result<T> = std::result::Result<T, ExtractorError>;

/// Independent k-means++ initialisations per fit; the lowest-inertia result is kept.
pub const RESTARTS: usize = 8;

/// Length of an [`appearance`] feature: mean R, G, B in `[0, 1]`, box width / 8, box height / 8.
pub const APPEARANCE_DIM: usize = 5;

/// File name of a saved [`KMeans`].
const TYPES_FILE: &str = "types.json";

/// Box sizes enter the feature divided by this many pixels (a ball is 0.5, a paddle 1 × 0.25).
const SIZE_SCALE: f32 = 8.0;

/// The appearance feature of one detection in a frame: the mean RGB (scaled to `[0, 1]`) of the
/// pixels inside its box that differ from the frame's dominant (background) colour — of all the
/// box's pixels when none differ — then the box's width and height divided by 8.
///
/// Errors when `pixels` is not one frame of `size` or the box has non-finite edges.
pub fn appearance(pixels: &[u8], size: FrameSize, det: &Detection) -> Result<Vec<f32>> {
    check_frame(pixels, size)?;
    appearance_on(pixels, size, det, dominant_color(pixels))
}

/// [`appearance`] of every detection of one frame (the background is computed once).
pub fn appearances(pixels: &[u8], size: FrameSize, dets: &[Detection]) -> Result<Vec<Vec<f32>>> {
    check_frame(pixels, size)?;
    let bg = dominant_color(pixels);
    dets.iter().map(|d| appearance_on(pixels, size, d, bg)).collect()
}

/// Checks that `pixels` is one RGB frame of `size`.
fn check_frame(pixels: &[u8], size: FrameSize) -> Result<()> {
    if pixels.len() != size.rgb_len() || size.width == 0 || size.height == 0 {
        return Err(ExtractorError::invalid(
            "pixels",
            format!("{} bytes for one {}x{}x3 frame", pixels.len(), size.width, size.height),
        ));
    }
    Ok(())
}

/// [`appearance`] with the background colour given.
fn appearance_on(pixels: &[u8], size: FrameSize, det: &Detection, bg: [u8; 3]) -> Result<Vec<f32>> {
    let b = det.bbox;
    if ![b.x0, b.y0, b.x1, b.y1].iter().all(|v| v.is_finite()) {
        return Err(ExtractorError::invalid("bbox", format!("non-finite box {b:?}")));
    }
    let (w, h) = (size.width as usize, size.height as usize);
    // Pixels whose centre lies inside the box, at least one pixel (the one under the centre).
    let clip = |lo: f32, hi: f32, n: usize| {
        let a = (lo.round().max(0.0) as usize).min(n - 1);
        let z = (hi.round().max(0.0) as usize).clamp(a + 1, n);
        (a, z)
    };
    let (x0, x1) = clip(b.x0, b.x1, w);
    let (y0, y1) = clip(b.y0, b.y1, h);
    let (mut fg, mut all) = (([0u64; 3], 0u64), ([0u64; 3], 0u64));
    for y in y0..y1 {
        for x in x0..x1 {
            let i = (y * w + x) * 3;
            let px = [pixels[i], pixels[i + 1], pixels[i + 2]];
            for (acc, n) in [(&mut all, true), (&mut fg, px != bg)] {
                if n {
                    acc.0.iter_mut().zip(px).for_each(|(a, v)| *a += v as u64);
                    acc.1 += 1;
                }
            }
        }
    }
    let (sum, n) = if fg.1 > 0 { fg } else { all };
    let mut f: Vec<f32> = sum.iter().map(|&s| s as f32 / (n.max(1) as f32 * 255.0)).collect();
    f.push((b.x1 - b.x0).max(0.0) / SIZE_SCALE);
    f.push((b.y1 - b.y0).max(0.0) / SIZE_SCALE);
    Ok(f)
}

/// A fitted k-means model: `k` centres in feature space. Saved as `types.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KMeans {
    /// The cluster centres; cluster `i` is type id `i`.
    pub centroids: Vec<Vec<f32>>,
    /// Sum of squared distances of the fitted points to their nearest centre.
    pub inertia: f64,
}

/// Squared Euclidean distance.
fn dist2(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum()
}

/// Index and squared distance of the centre nearest to `p` (first on ties).
fn nearest(centroids: &[Vec<f32>], p: &[f32]) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (i, c) in centroids.iter().enumerate() {
        let d = dist2(c, p);
        if d < best.1 {
            best = (i, d);
        }
    }
    best
}

impl KMeans {
    /// Clusters `points` into `k` groups: k-means++ seeding from `StdRng::seed_from_u64(seed)`,
    /// up to `max_iter` Lloyd iterations, [`RESTARTS`] restarts, lowest inertia kept.
    ///
    /// Errors for `k = 0`, `k > 256` (type ids are `u8`), fewer points than `k`, points of
    /// different (or zero) dimension, and non-finite values.
    pub fn fit(points: &[Vec<f32>], k: usize, seed: u64, max_iter: usize) -> Result<Self> {
        if k == 0 || k > 256 {
            return Err(ExtractorError::invalid("k", format!("{k}: must be in 1..=256")));
        }
        if points.len() < k {
            return Err(ExtractorError::invalid(
                "points",
                format!("{} points for k = {k}", points.len()),
            ));
        }
        let dim = points[0].len();
        if dim == 0 {
            return Err(ExtractorError::invalid("points", "zero-dimensional features"));
        }
        for (i, p) in points.iter().enumerate() {
            if p.len() != dim {
                return Err(ExtractorError::invalid(
                    "points",
                    format!("point {i} has {} dimensions, point 0 has {dim}", p.len()),
                ));
            }
            if !p.iter().all(|v| v.is_finite()) {
                return Err(ExtractorError::invalid(
                    "points",
                    format!("point {i} is not finite: {p:?}"),
                ));
            }
        }
        let mut rng = StdRng::seed_from_u64(seed);
        let mut best: Option<KMeans> = None;
        for _ in 0..RESTARTS {
            let run = lloyd(points, plus_plus(points, k, &mut rng), max_iter);
            if best.as_ref().is_none_or(|b| run.inertia < b.inertia) {
                best = Some(run);
            }
        }
        best.ok_or_else(|| ExtractorError::invalid("k", "no restart ran"))
    }

    /// Number of clusters.
    pub fn k(&self) -> usize {
        self.centroids.len()
    }

    /// The cluster (type id) nearest to `feature`; errors when its dimension differs.
    pub fn assign(&self, feature: &[f32]) -> Result<u8> {
        let dim = self.centroids.first().map_or(0, Vec::len);
        if feature.len() != dim || dim == 0 {
            return Err(ExtractorError::invalid(
                "feature",
                format!("{} dimensions, the model has {dim}", feature.len()),
            ));
        }
        Ok(nearest(&self.centroids, feature).0 as u8)
    }

    /// Sets `type_id` of every detection of one frame from its [`appearance`].
    pub fn label(&self, pixels: &[u8], size: FrameSize, dets: &mut [Detection]) -> Result<()> {
        let feats = appearances(pixels, size, dets)?;
        for (d, f) in dets.iter_mut().zip(feats) {
            d.type_id = Some(self.assign(&f)?);
        }
        Ok(())
    }

    /// Writes `types.json` into `dir` (created if missing).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| ExtractorError::io(dir, e))?;
        let path = dir.join(TYPES_FILE);
        let json = serde_json::to_string_pretty(self).map_err(|e| ExtractorError::Format {
            path: path.clone(),
            what: e.to_string(),
        })?;
        std::fs::write(&path, json).map_err(|e| ExtractorError::io(&path, e))
    }

    /// Reads `types.json` from `dir`; errors name the file.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let path = dir.as_ref().join(TYPES_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let km: KMeans = serde_json::from_str(&text).map_err(|e| ExtractorError::Format {
            path: path.clone(),
            what: e.to_string(),
        })?;
        let dim = km.centroids.first().map_or(0, Vec::len);
        if km.centroids.is_empty()
            || km.centroids.len() > 256
            || dim == 0
            || km.centroids.iter().any(|c| c.len() != dim)
        {
            return Err(ExtractorError::Format {
                path,
                what: format!(
                    "centroids: need 1..=256 centres of one non-zero dimension, got {}",
                    km.centroids.len()
                ),
            });
        }
        Ok(km)
    }
}

/// k-means++ seeding: the first centre uniformly, each next one with probability ∝ D².
fn plus_plus(points: &[Vec<f32>], k: usize, rng: &mut StdRng) -> Vec<Vec<f32>> {
    let mut centroids = vec![points[rng.random_range(0..points.len())].clone()];
    let mut d2: Vec<f64> = points.iter().map(|p| dist2(p, &centroids[0])).collect();
    while centroids.len() < k {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 {
            let mut r = rng.random::<f64>() * total;
            let mut pick = points.len() - 1;
            for (i, &d) in d2.iter().enumerate() {
                if r < d {
                    pick = i;
                    break;
                }
                r -= d;
            }
            pick
        } else {
            // Every point coincides with a centre already: any point will do.
            rng.random_range(0..points.len())
        };
        centroids.push(points[pick].clone());
        for (d, p) in d2.iter_mut().zip(points) {
            *d = d.min(dist2(p, &centroids[centroids.len() - 1]));
        }
    }
    centroids
}

/// Lloyd's iterations from `centroids` until assignments stop changing or `max_iter`; an empty
/// cluster is moved to the point farthest from its centre.
fn lloyd(points: &[Vec<f32>], mut centroids: Vec<Vec<f32>>, max_iter: usize) -> KMeans {
    let (k, dim) = (centroids.len(), points[0].len());
    let mut assign: Vec<usize> = points.iter().map(|p| nearest(&centroids, p).0).collect();
    for _ in 0..max_iter {
        let mut sums = vec![vec![0f64; dim]; k];
        let mut counts = vec![0usize; k];
        for (p, &a) in points.iter().zip(&assign) {
            counts[a] += 1;
            for (s, v) in sums[a].iter_mut().zip(p) {
                *s += *v as f64;
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                centroids[c] = sums[c].iter().map(|s| (s / counts[c] as f64) as f32).collect();
            } else {
                let far = points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (i, nearest(&centroids, p).1))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(0, |(i, _)| i);
                centroids[c] = points[far].clone();
            }
        }
        let next: Vec<usize> = points.iter().map(|p| nearest(&centroids, p).0).collect();
        if next == assign {
            break;
        }
        assign = next;
    }
    let inertia = points.iter().map(|p| nearest(&centroids, p).1).sum();
    KMeans { centroids, inertia }
}

#[cfg(test)]
mod tests {
    use super::*;
    use orla_envs::BBox;

    /// Three tight blobs around (0,0), (5,5), (0,10) in 2-D, 20 points each.
    fn blobs(seed: u64) -> (Vec<Vec<f32>>, Vec<usize>) {
        let mut rng = StdRng::seed_from_u64(seed);
        let centres = [[0.0f32, 0.0], [5.0, 5.0], [0.0, 10.0]];
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        for i in 0..60 {
            let c = centres[i % 3];
            pts.push(vec![
                c[0] + rng.random_range(-0.5..0.5),
                c[1] + rng.random_range(-0.5..0.5),
            ]);
            truth.push(i % 3);
        }
        (pts, truth)
    }

    #[test]
    fn separates_clear_clusters() {
        let (pts, truth) = blobs(1);
        let km = KMeans::fit(&pts, 3, 7, 100).unwrap();
        assert_eq!(km.k(), 3);
        let labels: Vec<u8> = pts.iter().map(|p| km.assign(p).unwrap()).collect();
        // Each true blob maps to one cluster, and distinct blobs to distinct clusters.
        for t in 0..3 {
            let ids: std::collections::HashSet<u8> = truth
                .iter()
                .zip(&labels)
                .filter(|(a, _)| **a == t)
                .map(|(_, l)| *l)
                .collect();
            assert_eq!(ids.len(), 1, "blob {t} split: {ids:?}");
        }
        let distinct: std::collections::HashSet<u8> = labels.iter().copied().collect();
        assert_eq!(distinct.len(), 3);
        assert!(km.inertia < 60.0 * 0.5, "inertia {}", km.inertia);
    }

    #[test]
    fn deterministic_for_a_seed() {
        let (pts, _) = blobs(2);
        let a = KMeans::fit(&pts, 3, 5, 50).unwrap();
        let b = KMeans::fit(&pts, 3, 5, 50).unwrap();
        assert_eq!(a, b);
        // k = 1 is the mean.
        let one = KMeans::fit(&pts, 1, 0, 10).unwrap();
        let mean_x = pts.iter().map(|p| p[0]).sum::<f32>() / pts.len() as f32;
        assert!((one.centroids[0][0] - mean_x).abs() < 1e-4);
        // Fewer distinct points than k still succeeds (duplicate centres are allowed).
        let same = vec![vec![1.0, 1.0]; 4];
        assert_eq!(KMeans::fit(&same, 3, 0, 10).unwrap().inertia, 0.0);
    }

    #[test]
    fn errors_on_bad_input() {
        let (pts, _) = blobs(3);
        let invalid = |r: Result<KMeans>| matches!(r, Err(ExtractorError::Invalid { .. }));
        assert!(invalid(KMeans::fit(&pts, 0, 0, 10)));
        assert!(invalid(KMeans::fit(&pts[..2], 3, 0, 10)));
        assert!(invalid(KMeans::fit(&[vec![1.0, 2.0], vec![1.0]], 1, 0, 10)));
        assert!(invalid(KMeans::fit(&[vec![], vec![]], 1, 0, 10)));
        assert!(invalid(KMeans::fit(&[vec![f32::NAN]], 1, 0, 10)));
        assert!(invalid(KMeans::fit(&pts, 300, 0, 10)));
        let km = KMeans::fit(&pts, 3, 0, 10).unwrap();
        assert!(km.assign(&[1.0]).is_err());
    }

    #[test]
    fn appearance_separates_sprites_and_round_trips() {
        let (set, types) = crate::detector::tests::synthetic(12, 2, 4, 4);
        let size = FrameSize::DEFAULT;
        let mut feats = Vec::new();
        let mut truth = Vec::new();
        for (i, labels) in set.labels.iter().enumerate() {
            let frame = &set.frames[i * size.rgb_len()..(i + 1) * size.rgb_len()];
            let fs = appearances(frame, size, labels).unwrap();
            assert_eq!(fs.len(), labels.len());
            for (f, d) in fs.iter().zip(labels) {
                assert_eq!(f.len(), APPEARANCE_DIM);
                assert_eq!(*f, appearance(frame, size, d).unwrap());
            }
            feats.extend(fs);
            truth.extend(types[i].iter().copied());
        }
        // Disc colour 0 is (230, 50, 50): its mean colour is exact (background pixels excluded).
        let i = truth.iter().position(|&t| t == 0).unwrap();
        assert!((feats[i][0] - 230.0 / 255.0).abs() < 1e-6 && (feats[i][3] - 0.5).abs() < 1e-6);
        let km = KMeans::fit(&feats, 2, 1, 100).unwrap();
        let labels: Vec<u8> = feats.iter().map(|f| km.assign(f).unwrap()).collect();
        let agree = labels.iter().zip(&truth).filter(|(l, t)| **l == **t).count();
        let acc = agree.max(labels.len() - agree) as f32 / labels.len() as f32;
        assert_eq!(acc, 1.0);
        // label() sets the types; save/load round trip; errors name the file.
        let frame = &set.frames[..size.rgb_len()];
        let mut dets = set.labels[0].clone();
        km.label(frame, size, &mut dets).unwrap();
        assert!(dets.iter().all(|d| d.type_id.is_some()));
        let dir = std::env::temp_dir().join(format!("orla-kmeans-test-{}", std::process::id()));
        km.save(&dir).unwrap();
        let back = KMeans::load(&dir).unwrap();
        // serde_json's default float parsing may differ in the last bit of an f64.
        assert_eq!(back.centroids, km.centroids);
        assert!((back.inertia - km.inertia).abs() <= 1e-12 * km.inertia.max(1.0));
        std::fs::write(dir.join(TYPES_FILE), "{\"centroids\": [], \"inertia\": 0}").unwrap();
        assert!(KMeans::load(&dir).unwrap_err().to_string().contains(TYPES_FILE));
        std::fs::remove_dir_all(&dir).unwrap();
        // Bad input is an error, not a panic.
        assert!(appearance(&frame[1..], size, &dets[0]).is_err());
        let weird = Detection {
            bbox: BBox {
                x0: f32::NAN,
                y0: 0.0,
                x1: 1.0,
                y1: 1.0,
            },
            ..dets[0]
        };
        assert!(appearance(frame, size, &weird).is_err());
        // A box entirely off the frame still reads one clipped pixel.
        let off = Detection {
            bbox: BBox {
                x0: 100.0,
                y0: -9.0,
                x1: 120.0,
                y1: -5.0,
            },
            ..dets[0]
        };
        assert_eq!(appearance(frame, size, &off).unwrap().len(), APPEARANCE_DIM);
    }

    /// Real frames: k-means on the appearance of the gold boxes recovers every domain type of the
    /// balls domains (paddle vs ball; paddle vs green vs red ball), measured with `metrics`.
    #[test]
    fn types_of_real_balls_frames() {
        for (spec, k) in [("multitype-balls:green=2,red=2", 3), ("column-balls:balls=3", 2)] {
            let mut env = orla_envs::make_str(spec).unwrap();
            let size = env.frame_size();
            env.reset(3).unwrap();
            let mut rng = StdRng::seed_from_u64(4);
            let (mut frames, mut gold) = (Vec::new(), Vec::new());
            for _ in 0..60 {
                for _ in 0..3 {
                    let a = rng.random_range(0..env.num_actions());
                    if env.step(a).unwrap().done() {
                        env.reset(rng.random()).unwrap();
                    }
                }
                frames.push(env.render_new());
                let mut objs = Vec::new();
                env.objects(&mut objs);
                gold.push(objs);
            }
            let mut dets: Vec<Vec<Detection>> = gold
                .iter()
                .map(|g| g.iter().map(Detection::untyped).collect())
                .collect();
            let mut feats = Vec::new();
            for (f, d) in frames.iter().zip(&dets) {
                feats.extend(appearances(f.data(), size, d).unwrap());
            }
            let km = KMeans::fit(&feats, k, 0, 100).unwrap();
            for (f, d) in frames.iter().zip(&mut dets) {
                km.label(f.data(), size, d).unwrap();
            }
            let r = crate::metrics::evaluate(&dets, &gold, 0.5).unwrap();
            assert_eq!(r.type_accuracy, Some(1.0), "{spec}: {r}");
            assert_eq!(r.type_mapping.len(), k, "{spec}: {r}");
        }
    }
}
