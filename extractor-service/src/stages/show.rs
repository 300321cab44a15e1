//! A grid of frames with what an extractor found (boxes and centres) beside the gold boxes.

use std::path::PathBuf;

use orla_envs::{BBox, Frame, FrameSize, Rgb, Shape, Sprite};

use super::eval_frames;
use crate::dataset::FrameSet;
use crate::model::Model;
use crate::ExtractorError;

/// Colours of the overlay: the background between frames, gold boxes, found boxes and centres.
const GAP: Rgb = Rgb([40, 40, 40]);
const GOLD: Rgb = Rgb([255, 230, 0]);
const FOUND: Rgb = Rgb([255, 0, 255]);

/// Options of [`show`].
#[derive(Debug, Clone, PartialEq)]
pub struct ShowStage {
    /// An extractor directory.
    pub model: PathBuf,
    /// The instance to draw frames of, as a spec string.
    pub env: String,
    /// Frames in the grid (≥ 1), picked evenly from 3 evaluation episodes.
    pub frames: usize,
    /// Scale of each frame.
    pub scale: u32,
}

/// The grid [`show`] drew.
#[derive(Debug, Clone)]
pub struct Shown {
    /// The image.
    pub image: Frame,
    /// Frames in it.
    pub frames: usize,
    /// [`Model::kind`] of the extractor drawn.
    pub kind: &'static str,
}

/// Draw `stage.frames` frames of `stage.env`, each scaled by `stage.scale`, with gold boxes
/// (yellow) and the extractor's boxes and centres (magenta), in a near-square grid.
pub fn show(stage: &ShowStage) -> Result<Shown, ExtractorError> {
    if stage.frames == 0 {
        return Err(ExtractorError::invalid("frames", "0: draw at least 1 frame"));
    }
    let model = Model::load(&stage.model)?;
    let all = eval_frames(&stage.env, 3, 400)?;
    let step = (all.len() / stage.frames).max(1);
    let mut set = FrameSet::new(all.size);
    for i in (0..all.len()).step_by(step).take(stage.frames) {
        set.pixels.extend_from_slice(all.frame(i));
        set.gold.push(all.gold[i].clone());
    }
    let pred = model.detect(&set)?;
    let s = stage.scale.max(1);
    let (w, h) = (all.size.width * s, all.size.height * s);
    let cols = (set.len() as f32).sqrt().ceil() as u32;
    let rows = (set.len() as u32).div_ceil(cols);
    let gap = 4;
    let mut canvas = Frame::new(FrameSize {
        width: cols * (w + gap) - gap,
        height: rows * (h + gap) - gap,
    });
    canvas.fill(GAP);
    let scaled = |b: &BBox| BBox {
        x0: b.x0 * s as f32,
        y0: b.y0 * s as f32,
        x1: b.x1 * s as f32,
        y1: b.y1 * s as f32,
    };
    for (n, dets) in pred.iter().enumerate() {
        let mut frame = Frame::new(set.size);
        frame.data_mut().copy_from_slice(set.frame(n));
        let mut big = frame.upscale(s);
        for g in &set.gold[n] {
            big.outline(&scaled(&g.bbox), GOLD);
        }
        for d in dets {
            big.outline(&scaled(&d.bbox), FOUND);
            let c = [d.center[0] * s as f32, d.center[1] * s as f32];
            let dot = BBox {
                x0: c[0] - 1.5,
                y0: c[1] - 1.5,
                x1: c[0] + 1.5,
                y1: c[1] + 1.5,
            };
            big.draw(
                &dot,
                Sprite {
                    color: FOUND,
                    shape: Shape::Rect,
                },
            );
        }
        let (cx, cy) = ((n as u32 % cols) * (w + gap), (n as u32 / cols) * (h + gap));
        blit(&mut canvas, &big, cx, cy);
    }
    Ok(Shown {
        image: canvas,
        frames: set.len(),
        kind: model.kind(),
    })
}

/// Copy `src` into `dst` at `(x, y)` (clipped).
fn blit(dst: &mut Frame, src: &Frame, x: u32, y: u32) {
    let (dw, sw) = (dst.size().width as usize, src.size().width as usize);
    let rows = src.size().height.min(dst.size().height.saturating_sub(y)) as usize;
    let cols = src.size().width.min(dst.size().width.saturating_sub(x)) as usize;
    for r in 0..rows {
        let d = ((y as usize + r) * dw + x as usize) * 3;
        let s = r * sw * 3;
        let src_row = &src.data()[s..s + cols * 3];
        dst.data_mut()[d..d + cols * 3].copy_from_slice(src_row);
    }
}
