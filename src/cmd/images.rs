//! Writing frames to PNG and animated GIF files for people to look at.

use std::path::Path;

use anyhow::{bail, Context, Result};
use orla_envs::{Frame, GoldObject, Rgb};

/// Colour of the gold-box overlay.
const OVERLAY: Rgb = Rgb([255, 230, 0]);

/// An enlarged copy of `frame`, with the gold boxes outlined when `boxes` is given.
pub fn view(frame: &Frame, scale: u32, boxes: Option<&[GoldObject]>) -> Frame {
    let mut big = frame.upscale(scale);
    if let Some(objects) = boxes {
        let s = scale as f32;
        for o in objects {
            let b = orla_envs::BBox {
                x0: o.bbox.x0 * s,
                y0: o.bbox.y0 * s,
                x1: o.bbox.x1 * s,
                y1: o.bbox.y1 * s,
            };
            big.outline(&b, OVERLAY);
        }
    }
    big
}

/// The output kind, from the file extension.
pub enum ImageKind {
    /// One frame.
    Png,
    /// An animation.
    Gif,
}

/// Which kind `path` asks for; an error naming the path for any other extension.
pub fn kind_of(path: &Path) -> Result<ImageKind> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok(ImageKind::Png),
        Some("gif") => Ok(ImageKind::Gif),
        _ => bail!("output file {} must end in .png or .gif", path.display()),
    }
}

/// Save one RGB frame as PNG.
pub fn save_png(path: &Path, frame: &Frame) -> Result<()> {
    let s = frame.size();
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), s.width, s.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(frame.data())
        .and_then(|()| writer.finish())
        .with_context(|| format!("writing {}", path.display()))
}

/// NeuQuant's speed for the GIF palettes (1 is slowest and best, 30 fastest).
const GIF_QUANTISER_SPEED: i32 = 10;

/// Save frames as an endlessly looping GIF, `delay_ms` per frame (GIF counts in 10 ms).
pub fn save_gif(path: &Path, frames: &[Frame], delay_ms: u32) -> Result<()> {
    let Some(first) = frames.first() else {
        bail!("no frames to write to {}", path.display());
    };
    let side =
        |n: u32| u16::try_from(n).with_context(|| format!("a GIF frame is at most 65535 pixels a side, not {n}"));
    let (width, height) = (side(first.size().width)?, side(first.size().height)?);
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let writing = || format!("writing {}", path.display());
    let mut encoder = gif::Encoder::new(std::io::BufWriter::new(file), width, height, &[]).with_context(writing)?;
    encoder.set_repeat(gif::Repeat::Infinite).with_context(writing)?;
    let delay = u16::try_from(delay_ms.div_ceil(10)).unwrap_or(u16::MAX);
    for f in frames {
        if f.size() != first.size() {
            bail!("the frames for {} differ in size", path.display());
        }
        let mut frame = gif::Frame::from_rgb_speed(width, height, f.data(), GIF_QUANTISER_SPEED);
        frame.delay = delay;
        encoder.write_frame(&frame).with_context(writing)?;
    }
    Ok(())
}
