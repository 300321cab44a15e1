//! From an expert's centres to labelled boxes: the detector's training data (§3.1.2).
//!
//! Why this file exists: an expert gives K centres per frame, some of them duplicates (an instance
//! whose frame holds fewer objects than K) and none with a box. Labelling turns them into the
//! detections a detector can learn from, using only the frame and the instance's background (no
//! gold): a pixel is foreground when its colour is farther than `fg_threshold` from the
//! background's; each centre snaps to the foreground component it lies on (searched within
//! [`SNAP_RADIUS_PX`]); the component's extent is the box and its box centre the label's centre.
//! A centre with no foreground near it is dropped. A component is one object, labelled at its
//! middle whatever number of centres landed on it (extra ones are masks sharing the object, such as
//! two masks on the two ends of a paddle), unless it is too large to be one
//! ([`MAX_OBJECT_SIDE_PX`]) or it has the area of two objects (1.3 · (2r)² pixels, r the typical
//! object radius) and either holds centres at least [`min_separation`] apart or its one centre is
//! more than 0.75 r from its middle. Two 8-px Pizza discs side by side make one 16×8 component;
//! labelled at its middle, the point where they touch, they taught the Pizza detector to fire there
//! (`docs/results/extractor.md`, Pizza). The centres of such a component, less those closer than the
//! separation to one already kept, each keep their own position and a box of the frame's median
//! object size. A component whose shape the instance shows on most frames
//! ([`recurring_shapes`]) is one object whatever its area: objects keep their shape, two objects
//! touch now and then. Pong's paddles (2 × 10 px beside 3-px digits) are each one object, labelled
//! at their middle, where the area rule alone split each into two labels at its ends.

use std::io::{BufRead, BufWriter, Write};
use std::path::Path;

use orla_envs::{BBox, FrameSize};

use crate::{Detection, ExtractorError};

/// How far (px) from an expert's centre a foreground pixel is looked for.
pub const SNAP_RADIUS_PX: i32 = 3;
/// Components wider or taller than this (px) are taken as several touching objects.
pub const MAX_OBJECT_SIDE_PX: f32 = 16.0;

/// How far apart (px) two centres on one component must be to count as two objects: 1.5 object
/// radii (two touching objects' centres are 2 radii apart; a second mask on the same object sits
/// within one radius, on its rim), and at least 2 px.
pub fn min_separation(object_radius_px: f32) -> f32 {
    (1.5 * object_radius_px).max(2.0)
}

/// Half the typical object side (px): the median, over the foreground components of up to 500
/// frames, of half the larger side of the component's box. No gold: components come from the
/// frame and the background alone. `None` when the frames show no foreground.
pub fn typical_object_radius(
    frames: impl Iterator<Item = impl AsRef<[u8]>>,
    size: FrameSize,
    background: &[u8],
    threshold: f32,
) -> Option<f32> {
    let mut halves: Vec<f32> = frames
        .take(500)
        .flat_map(|f| {
            let (_, boxes) = components(&foreground(f.as_ref(), background, threshold), size);
            boxes.into_iter().map(|b| (b.x1 - b.x0).max(b.y1 - b.y0) / 2.0)
        })
        .collect();
    if halves.is_empty() {
        return None;
    }
    halves.sort_by(f32::total_cmp);
    Some(halves[halves.len() / 2])
}

/// A shape is recurring when at least this fraction of the sampled frames shows it.
pub const RECURRING_FRACTION: f32 = 0.5;

/// The box sizes `[w, h]` (px) that at least [`RECURRING_FRACTION`] of up to 500 frames show as a
/// foreground component, within 1 px on each side (a resized frame rounds an object's sides either
/// way). No gold: components come from the frame and the background alone. Measured on the
/// training frames: Pong's paddles (2 × 9–11 px) are on nearly every frame, two touching Pizza
/// discs (8 × 16) on 15% (2 pizzas) to 29% (5 pizzas).
pub fn recurring_shapes(
    frames: impl Iterator<Item = impl AsRef<[u8]>>,
    size: FrameSize,
    background: &[u8],
    threshold: f32,
) -> Vec<[f32; 2]> {
    let per_frame: Vec<Vec<[f32; 2]>> = frames
        .take(500)
        .map(|f| {
            let (_, boxes) = components(&foreground(f.as_ref(), background, threshold), size);
            let mut shapes: Vec<[f32; 2]> = boxes.iter().map(shape).collect();
            shapes.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
            shapes.dedup();
            shapes
        })
        .collect();
    let mut candidates: Vec<[f32; 2]> = per_frame.iter().flatten().copied().collect();
    candidates.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    candidates.dedup();
    let needed = RECURRING_FRACTION * per_frame.len() as f32;
    candidates
        .into_iter()
        .filter(|c| {
            let showing = per_frame.iter().filter(|f| f.iter().any(|s| near_shape(s, c))).count();
            !per_frame.is_empty() && showing as f32 >= needed
        })
        .collect()
}

/// A box's `[w, h]`.
fn shape(b: &BBox) -> [f32; 2] {
    [b.x1 - b.x0, b.y1 - b.y0]
}

/// Whether two shapes are within 1 px on each side.
fn near_shape(a: &[f32; 2], b: &[f32; 2]) -> bool {
    (a[0] - b[0]).abs() <= 1.0 && (a[1] - b[1]).abs() <= 1.0
}

/// What [`label_frame`] knows of an instance besides a frame and its centres: its background and
/// the statistics of its objects, all from frames alone.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRules<'a> {
    /// The instance's background (the expert's).
    pub background: &'a [u8],
    /// A pixel is foreground when farther than this from the background (Euclidean RGB in 0..1).
    pub fg_threshold: f32,
    /// The typical object radius ([`typical_object_radius`]; 0 when unknown).
    pub object_radius_px: f32,
    /// The instance's recurring shapes ([`recurring_shapes`]).
    pub recurring: Vec<[f32; 2]>,
}

impl<'a> LabelRules<'a> {
    /// The rules of an instance: its expert's background, threshold and object radius, and the
    /// recurring shapes of `frames` (the frames being labelled).
    pub fn new(
        background: &'a [u8],
        fg_threshold: f32,
        object_radius_px: f32,
        frames: impl Iterator<Item = impl AsRef<[u8]>>,
        size: FrameSize,
    ) -> Self {
        let recurring = recurring_shapes(frames, size, background, fg_threshold);
        Self {
            background,
            fg_threshold,
            object_radius_px,
            recurring,
        }
    }
}

/// Which pixels differ from the background by more than `threshold` (Euclidean RGB in 0..1).
pub fn foreground(frame: &[u8], background: &[u8], threshold: f32) -> Vec<bool> {
    let t2 = threshold * threshold * 255.0 * 255.0;
    frame
        .chunks_exact(3)
        .zip(background.chunks_exact(3))
        .map(|(p, b)| {
            let d2: f32 = (0..3).map(|c| (p[c] as f32 - b[c] as f32).powi(2)).sum();
            d2 > t2
        })
        .collect()
}

/// The 4-connected foreground components of a frame: a component id per pixel (`u32::MAX` for
/// background) and each component's box.
fn components(fg: &[bool], size: FrameSize) -> (Vec<u32>, Vec<BBox>) {
    let (w, h) = (size.width as usize, size.height as usize);
    let mut id = vec![u32::MAX; w * h];
    let mut boxes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !fg[start] || id[start] != u32::MAX {
            continue;
        }
        let c = boxes.len() as u32;
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        id[start] = c;
        stack.push(start);
        while let Some(j) = stack.pop() {
            let (x, y) = (j % w, j / w);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x + 1);
            y1 = y1.max(y + 1);
            let mut visit = |n: usize| {
                if fg[n] && id[n] == u32::MAX {
                    id[n] = c;
                    stack.push(n);
                }
            };
            if x > 0 {
                visit(j - 1);
            }
            if x + 1 < w {
                visit(j + 1);
            }
            if y > 0 {
                visit(j - w);
            }
            if y + 1 < h {
                visit(j + w);
            }
        }
        boxes.push(BBox {
            x0: x0 as f32,
            y0: y0 as f32,
            x1: x1 as f32,
            y1: y1 as f32,
        });
    }
    (id, boxes)
}

/// The labels of one frame from an expert's centres (module doc).
pub fn label_frame(frame: &[u8], size: FrameSize, rules: &LabelRules<'_>, centres: &[[f32; 2]]) -> Vec<Detection> {
    let object_radius_px = rules.object_radius_px;
    let fg = foreground(frame, rules.background, rules.fg_threshold);
    let (id, boxes) = components(&fg, size);
    let (w, h) = (size.width as i32, size.height as i32);
    // Each centre's component: the nearest foreground pixel within the snap radius.
    let snapped: Vec<Option<u32>> = centres
        .iter()
        .map(|c| {
            let (cx, cy) = (c[0] - 0.5, c[1] - 0.5);
            let mut best: Option<(f32, u32)> = None;
            for dy in -SNAP_RADIUS_PX..=SNAP_RADIUS_PX {
                for dx in -SNAP_RADIUS_PX..=SNAP_RADIUS_PX {
                    let (x, y) = (cx.round() as i32 + dx, cy.round() as i32 + dy);
                    if x < 0 || y < 0 || x >= w || y >= h {
                        continue;
                    }
                    let comp = id[(y * w + x) as usize];
                    if comp == u32::MAX {
                        continue;
                    }
                    let d = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    if best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, comp));
                    }
                }
            }
            best.map(|(_, comp)| comp)
        })
        .collect();
    let small = |b: &BBox| b.x1 - b.x0 <= MAX_OBJECT_SIDE_PX && b.y1 - b.y0 <= MAX_OBJECT_SIDE_PX;
    let sep = min_separation(object_radius_px);
    // Per component, its centres with duplicates (closer than `sep` to a kept one) dropped.
    let mut kept: Vec<Vec<[f32; 2]>> = vec![Vec::new(); boxes.len()];
    for (c, comp) in centres.iter().zip(&snapped) {
        let Some(comp) = *comp else { continue };
        let on = &mut kept[comp as usize];
        if on.iter().all(|k| (k[0] - c[0]).hypot(k[1] - c[1]) >= sep) {
            on.push(*c);
        }
    }
    // One object per component (extra centres on it are masks sharing the object), unless the
    // component is too large for one, or it has the area of two objects and the expert put
    // separated centres on it or its one centre off the middle (it found one of two touching
    // objects: the middle is where they touch), and its shape is not a recurring one.
    let mut area = vec![0f32; boxes.len()];
    for &c in id.iter().filter(|&&c| c != u32::MAX) {
        area[c as usize] += 1.0;
    }
    let two_objects_area = 1.3 * (2.0 * object_radius_px).powi(2);
    let off_middle = 0.75 * object_radius_px;
    let recurring = |i: usize| rules.recurring.iter().any(|r| near_shape(&shape(&boxes[i]), r));
    let touching = |i: usize| {
        let c = boxes[i].center();
        object_radius_px > 0.0
            && !recurring(i)
            && area[i] >= two_objects_area
            && (kept[i].len() >= 2 || kept[i].iter().any(|k| (k[0] - c[0]).hypot(k[1] - c[1]) > off_middle))
    };
    let single = |i: usize| small(&boxes[i]) && !touching(i);
    // The median size of this frame's single-object components, for merged ones.
    let mut sides: Vec<(f32, f32)> = (0..boxes.len())
        .filter(|&i| single(i))
        .map(|i| (boxes[i].x1 - boxes[i].x0, boxes[i].y1 - boxes[i].y0))
        .collect();
    sides.sort_by(|a, b| (a.0 * a.1).total_cmp(&(b.0 * b.1)));
    let (mw, mh) = sides.get(sides.len() / 2).copied().unwrap_or((4.0, 4.0));
    let mut out: Vec<Detection> = Vec::new();
    for (i, on) in kept.iter().enumerate() {
        if on.is_empty() {
            continue;
        }
        if single(i) {
            out.push(Detection {
                center: boxes[i].center(),
                bbox: boxes[i],
                type_id: None,
                score: 1.0,
            });
            continue;
        }
        for c in on {
            out.push(Detection {
                center: *c,
                bbox: BBox {
                    x0: c[0] - mw / 2.0,
                    y0: c[1] - mh / 2.0,
                    x1: c[0] + mw / 2.0,
                    y1: c[1] + mh / 2.0,
                },
                type_id: None,
                score: 1.0,
            });
        }
    }
    out
}

/// Write labels, one line per frame: a JSON array of `[cx, cy, x0, y0, x1, y1]` arrays in pixels.
pub fn save_labels(path: &Path, labels: &[Vec<Detection>]) -> Result<(), ExtractorError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| ExtractorError::io(dir, e))?;
    }
    let file = std::fs::File::create(path).map_err(|e| ExtractorError::io(path, e))?;
    let mut w = BufWriter::new(file);
    for frame in labels {
        let rows: Vec<[f32; 6]> = frame
            .iter()
            .map(|d| [d.center[0], d.center[1], d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1])
            .collect();
        let line = serde_json::to_string(&rows).expect("numbers serialise");
        writeln!(w, "{line}").map_err(|e| ExtractorError::io(path, e))?;
    }
    w.flush().map_err(|e| ExtractorError::io(path, e))
}

/// Read what [`save_labels`] wrote; every value must be finite.
pub fn load_labels(path: &Path) -> Result<Vec<Vec<Detection>>, ExtractorError> {
    let file = std::fs::File::open(path).map_err(|e| ExtractorError::io(path, e))?;
    let mut out = Vec::new();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|e| ExtractorError::io(path, e))?;
        let bad = |what: String| ExtractorError::Format {
            path: path.to_path_buf(),
            what: format!("line {}: {what}", n + 1),
        };
        let rows: Vec<[f32; 6]> = serde_json::from_str(&line).map_err(|e| bad(e.to_string()))?;
        let frame = rows
            .into_iter()
            .map(|r| {
                if r.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!("non-finite value in {r:?}")));
                }
                Ok(Detection {
                    center: [r[0], r[1]],
                    bbox: BBox {
                        x0: r[2],
                        y0: r[3],
                        x1: r[4],
                        y1: r[5],
                    },
                    type_id: None,
                    score: 1.0,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        out.push(frame);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use orla_envs::{Frame, Rgb, Shape, Sprite};

    const SIZE: FrameSize = FrameSize { width: 48, height: 48 };

    fn frame(boxes: &[BBox]) -> (Frame, Vec<u8>) {
        let mut f = Frame::new(SIZE);
        f.fill(Rgb([0, 0, 60]));
        let bg = f.data().to_vec();
        for b in boxes {
            f.draw(
                b,
                Sprite {
                    color: Rgb([250, 250, 250]),
                    shape: Shape::Disc,
                },
            );
        }
        (f, bg)
    }

    /// The rules of a frame with no recurring shape.
    fn rules(bg: &[u8], object_radius_px: f32) -> LabelRules<'_> {
        LabelRules {
            background: bg,
            fg_threshold: 0.1,
            object_radius_px,
            recurring: Vec::new(),
        }
    }

    fn bbox(x0: f32, y0: f32, side: f32) -> BBox {
        BBox {
            x0,
            y0,
            x1: x0 + side,
            y1: y0 + side,
        }
    }

    #[test]
    fn centres_snap_to_objects_and_duplicates_and_misses_are_dropped() {
        let (f, bg) = frame(&[bbox(10.0, 10.0, 4.0), bbox(30.0, 20.0, 4.0)]);
        // Two centres near ball 1 (a duplicate), one 1.5 px off ball 2, one on the background.
        let centres = [[12.3, 11.6], [11.5, 12.5], [33.0, 22.5], [40.0, 40.0]];
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 0.0), &centres);
        assert_eq!(labels.len(), 2, "{labels:?}");
        assert_eq!(labels[0].center, [12.0, 12.0]);
        assert_eq!(labels[1].center, [32.0, 22.0]);
        assert_eq!(labels[1].bbox, bbox(30.0, 20.0, 4.0));

        let path = std::env::temp_dir().join(format!("orla-labels-{}.jsonl", std::process::id()));
        save_labels(&path, &[labels.clone(), vec![]]).unwrap();
        assert_eq!(load_labels(&path).unwrap(), vec![labels, vec![]]);
        std::fs::write(&path, "[[1,2,3]]\n").unwrap();
        let err = load_labels(&path).unwrap_err().to_string();
        assert!(err.contains("line 1"), "{err}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn touching_objects_keep_their_own_centres() {
        // A row of five touching 4-px balls makes one 20-px component: too large for one object.
        let row: Vec<BBox> = (0..5).map(|i| bbox(4.0 + 4.0 * i as f32, 30.0, 4.0)).collect();
        let (f, bg) = frame(&row);
        let centres = [[6.0, 32.0], [14.0, 32.0], [14.5, 32.0]];
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 0.0), &centres);
        assert_eq!(labels.len(), 2, "{labels:?}");
        assert_eq!(labels[0].center, [6.0, 32.0]);
    }

    #[test]
    fn side_by_side_discs_are_two_objects_and_a_rim_duplicate_is_dropped() {
        // Two 8-px discs in neighbouring cells touch: one 16x8 component, small enough for one
        // object, but the expert put centres 8 px apart on it (and a third on the left disc's rim).
        let (f, bg) = frame(&[bbox(8.0, 8.0, 8.0), bbox(16.0, 8.0, 8.0)]);
        let radius = typical_object_radius(std::iter::once(f.data()), SIZE, &bg, 0.1);
        assert_eq!(radius, Some(8.0), "one 16-px component: half its larger side");
        let centres = [[12.0, 12.0], [20.0, 12.0], [9.5, 12.0]];
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 4.0), &centres);
        let found: Vec<[f32; 2]> = labels.iter().map(|d| d.center).collect();
        assert_eq!(found, vec![[12.0, 12.0], [20.0, 12.0]]);
        // One centre on the pair: it keeps its own position rather than the pair's middle.
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 4.0), &[[20.0, 12.5]]);
        assert_eq!(labels.iter().map(|d| d.center).collect::<Vec<_>>(), vec![[20.0, 12.5]]);
        // A paddle (8x2) with a mask on each end is one object, labelled at its middle.
        let paddle = BBox {
            x0: 20.0,
            y0: 40.0,
            x1: 28.0,
            y1: 42.0,
        };
        let (mut f, bg) = frame(&[]);
        f.draw(
            &paddle,
            Sprite {
                color: Rgb([250, 250, 250]),
                shape: Shape::Rect,
            },
        );
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 2.0), &[[21.0, 41.0], [27.0, 41.0]]);
        assert_eq!(labels.iter().map(|d| d.center).collect::<Vec<_>>(), vec![[24.0, 41.0]]);
        // With ball-sized objects the same two centres on an isolated disc are one object.
        let (f, bg) = frame(&[bbox(8.0, 8.0, 8.0)]);
        let labels = label_frame(f.data(), SIZE, &rules(&bg, 1.0), &[[11.5, 12.0], [12.5, 12.0]]);
        assert_eq!(labels.len(), 1, "{labels:?}");
        assert_eq!(labels[0].bbox, bbox(8.0, 8.0, 8.0));
        let empty = frame(&[]);
        assert_eq!(
            typical_object_radius(std::iter::once(empty.0.data()), SIZE, &empty.1, 0.1),
            None
        );
    }

    /// A paddle 2 × 10 px beside 3-px objects has the area of two of them: the area rule alone
    /// splits it at the expert's two centres (its ends); shown on most frames, it is one object
    /// labelled at its middle. A shape on fewer than half the frames is still split.
    #[test]
    fn a_shape_shown_on_most_frames_is_one_object() {
        let paddle = BBox {
            x0: 40.0,
            y0: 20.0,
            x1: 42.0,
            y1: 30.0,
        };
        let draw = |ball_x: f32, with_paddle: bool| {
            let (mut f, bg) = frame(&[bbox(ball_x, 5.0, 3.0)]);
            if with_paddle {
                f.draw(
                    &paddle,
                    Sprite {
                        color: Rgb([250, 250, 250]),
                        shape: Shape::Rect,
                    },
                );
            }
            (f, bg)
        };
        let ends = [[41.0, 21.5], [41.0, 28.5]];
        let (f, bg) = draw(5.0, true);
        let split = label_frame(f.data(), SIZE, &rules(&bg, 1.5), &ends);
        assert_eq!(split.len(), 2, "the area rule alone: {split:?}");

        // The paddle on 6 of 10 frames (a ball moving on all): recurring; the ball's 3x3 too.
        let frames: Vec<Frame> = (0..10).map(|i| draw(2.0 + 3.0 * i as f32, i < 6).0).collect();
        let shapes = recurring_shapes(frames.iter().map(|f| f.data()), SIZE, &bg, 0.1);
        assert_eq!(shapes, vec![[2.0, 10.0], [3.0, 3.0]]);
        let rules = LabelRules::new(&bg, 0.1, 1.5, frames.iter().map(|f| f.data()), SIZE);
        assert_eq!(rules.recurring, shapes);
        let one = label_frame(f.data(), SIZE, &rules, &ends);
        assert_eq!(one.iter().map(|d| d.center).collect::<Vec<_>>(), vec![[41.0, 25.0]]);
        assert_eq!(one[0].bbox, paddle);

        // On 4 of 10 frames it is not recurring, and is split again.
        let frames: Vec<Frame> = (0..10).map(|i| draw(2.0 + 3.0 * i as f32, i < 4).0).collect();
        let rules = LabelRules::new(&bg, 0.1, 1.5, frames.iter().map(|f| f.data()), SIZE);
        assert_eq!(rules.recurring, vec![[3.0, 3.0]]);
        assert_eq!(label_frame(f.data(), SIZE, &rules, &ends).len(), 2);
    }
}
