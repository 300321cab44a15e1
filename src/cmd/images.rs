//! Writing frames to PNG and animated GIF files for people to look at.

use std::path::Path;

use anyhow::{bail, Context, Result};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, RgbaImage};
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
    image::save_buffer(path, frame.data(), s.width, s.height, image::ColorType::Rgb8)
        .with_context(|| format!("writing {}", path.display()))
}

/// Save frames as an endlessly looping GIF, `delay_ms` per frame.
pub fn save_gif(path: &Path, frames: &[Frame], delay_ms: u32) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite)?;
    for f in frames {
        let s = f.size();
        let rgba: Vec<u8> = f.data().chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
        let img = RgbaImage::from_raw(s.width, s.height, rgba).context("frame buffer size")?;
        enc.encode_frame(image::Frame::from_parts(
            img,
            0,
            0,
            Delay::from_numer_denom_ms(delay_ms, 1),
        ))
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
