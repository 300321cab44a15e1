//! RGB frames, gold objects and the one renderer every domain shares.
//!
//! Domains never draw pixels themselves: they list their objects ([`GoldObject`]: type, centre and
//! pixel box) and [`draw_objects`] paints each object's [`Sprite`] into its box on the domain's
//! fixed background. The gold list is therefore exactly what is on screen: one sprite per gold
//! object, at the gold position, which is what the extractor is later measured against.

/// A frame size in pixels. Both sides are multiples of 16 (the U-Net halves them four times).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl FrameSize {
    /// The default 48×48.
    pub const DEFAULT: FrameSize = FrameSize { width: 48, height: 48 };

    /// Bytes of one RGB frame of this size.
    pub fn rgb_len(self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Rgb(pub [u8; 3]);

/// An axis-aligned box in pixel coordinates: pixel `i` covers `[i, i+1)`, so `x1`/`y1` are exclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BBox {
    /// Left edge.
    pub x0: f32,
    /// Top edge.
    pub y0: f32,
    /// Right edge (exclusive).
    pub x1: f32,
    /// Bottom edge (exclusive).
    pub y1: f32,
}

impl BBox {
    /// The box's centre `[x, y]`.
    pub fn center(&self) -> [f32; 2] {
        [(self.x0 + self.x1) * 0.5, (self.y0 + self.y1) * 0.5]
    }

    /// The pixel-aligned box of a `w`×`h` world-unit object centred at world `(cx, cy)`, for a
    /// world of `world_w`×`world_h` units rendered into `size`. Edges are rounded to whole pixels
    /// and the box is clipped to the frame.
    pub fn from_world(
        (cx, cy): (f32, f32),
        (w, h): (f32, f32),
        (world_w, world_h): (f32, f32),
        size: FrameSize,
    ) -> BBox {
        let sx = size.width as f32 / world_w;
        let sy = size.height as f32 / world_h;
        let pw = (w * sx).round().max(1.0);
        let ph = (h * sy).round().max(1.0);
        let x0 = ((cx - w * 0.5) * sx).round();
        let y0 = ((cy - h * 0.5) * sy).round();
        BBox {
            x0: x0.clamp(0.0, size.width as f32),
            y0: y0.clamp(0.0, size.height as f32),
            x1: (x0 + pw).clamp(0.0, size.width as f32),
            y1: (y0 + ph).clamp(0.0, size.height as f32),
        }
    }
}

/// One object of the ground truth: its type (an index into the domain's type names), centre and box,
/// in pixels of the rendered frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoldObject {
    /// Index into [`crate::DomainInfo::type_names`].
    pub type_id: u8,
    /// Centre `[x, y]` in pixels (the centre of `bbox`).
    pub center: [f32; 2],
    /// Pixel box of the drawn sprite.
    pub bbox: BBox,
}

impl GoldObject {
    /// An object whose centre is its box's centre.
    pub fn new(type_id: u8, bbox: BBox) -> Self {
        Self {
            type_id,
            center: bbox.center(),
            bbox,
        }
    }
}

/// The shape a sprite fills inside its box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// The whole box.
    Rect,
    /// The disc inscribed in the box (pixels whose centre is inside the ellipse).
    Disc,
}

/// How one object type is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sprite {
    /// Fill colour.
    pub color: Rgb,
    /// Fill shape.
    pub shape: Shape,
}

/// An RGB u8 image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    size: FrameSize,
    data: Vec<u8>,
}

impl Frame {
    /// A black frame of `size`.
    pub fn new(size: FrameSize) -> Self {
        Self {
            size,
            data: vec![0; size.rgb_len()],
        }
    }

    /// The frame's size.
    pub fn size(&self) -> FrameSize {
        self.size
    }

    /// The pixels, row-major RGB.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Mutable pixels, row-major RGB.
    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// The colour at `(x, y)`.
    pub fn pixel(&self, x: u32, y: u32) -> Rgb {
        let i = (y as usize * self.size.width as usize + x as usize) * 3;
        Rgb([self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    /// Fill the whole frame with one colour.
    pub fn fill(&mut self, color: Rgb) {
        // Fill the first row pixel by pixel, then copy rows: a memcpy per row is the fast path.
        let row = self.size.width as usize * 3;
        for px in self.data[..row].chunks_exact_mut(3) {
            px.copy_from_slice(&color.0);
        }
        let (first, rest) = self.data.split_at_mut(row);
        for r in rest.chunks_exact_mut(row) {
            r.copy_from_slice(first);
        }
    }

    /// Paint `sprite` into `bbox` (clipped to the frame).
    pub fn draw(&mut self, bbox: &BBox, sprite: Sprite) {
        let w = self.size.width as usize;
        let x0 = bbox.x0.max(0.0) as usize;
        let y0 = bbox.y0.max(0.0) as usize;
        let x1 = (bbox.x1.min(self.size.width as f32)) as usize;
        let y1 = (bbox.y1.min(self.size.height as f32)) as usize;
        if x0 >= x1 || y0 >= y1 {
            return;
        }
        let [cx, cy] = bbox.center();
        let (rx, ry) = ((bbox.x1 - bbox.x0) * 0.5, (bbox.y1 - bbox.y0) * 0.5);
        for y in y0..y1 {
            let row = &mut self.data[(y * w) * 3..(y * w + w) * 3];
            for x in x0..x1 {
                if sprite.shape == Shape::Disc {
                    let dx = (x as f32 + 0.5 - cx) / rx;
                    let dy = (y as f32 + 0.5 - cy) / ry;
                    if dx * dx + dy * dy > 1.0 {
                        continue;
                    }
                }
                row[x * 3..x * 3 + 3].copy_from_slice(&sprite.color.0);
            }
        }
    }

    /// Draw a one-pixel box outline (for overlays; never part of an observation).
    pub fn outline(&mut self, bbox: &BBox, color: Rgb) {
        let (w, h) = (self.size.width as i64, self.size.height as i64);
        let x0 = (bbox.x0.floor() as i64 - 1).clamp(0, w - 1);
        let y0 = (bbox.y0.floor() as i64 - 1).clamp(0, h - 1);
        let x1 = (bbox.x1.ceil() as i64).clamp(0, w - 1);
        let y1 = (bbox.y1.ceil() as i64).clamp(0, h - 1);
        let mut put = |x: i64, y: i64| {
            let i = (y as usize * w as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&color.0);
        };
        for x in x0..=x1 {
            put(x, y0);
            put(x, y1);
        }
        for y in y0..=y1 {
            put(x0, y);
            put(x1, y);
        }
    }

    /// A copy enlarged `factor` times with nearest-neighbour sampling (for viewing).
    pub fn upscale(&self, factor: u32) -> Frame {
        let f = factor.max(1) as usize;
        let (w, h) = (self.size.width as usize, self.size.height as usize);
        let size = FrameSize {
            width: (w * f) as u32,
            height: (h * f) as u32,
        };
        let mut out = Frame::new(size);
        for y in 0..h * f {
            for x in 0..w * f {
                let src = ((y / f) * w + x / f) * 3;
                let dst = (y * w * f + x) * 3;
                out.data[dst..dst + 3].copy_from_slice(&self.data[src..src + 3]);
            }
        }
        out
    }
}

/// Paint `background` and then every object's sprite, in list order (later objects cover earlier).
pub fn draw_objects(frame: &mut Frame, background: Rgb, sprites: &[Sprite], objects: &[GoldObject]) {
    frame.fill(background);
    for o in objects {
        frame.draw(&o.bbox, sprites[o.type_id as usize]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_boxes_are_pixel_aligned_and_centred() {
        let b = BBox::from_world((24.0, 10.0), (4.0, 4.0), (48.0, 48.0), FrameSize::DEFAULT);
        assert_eq!((b.x0, b.y0, b.x1, b.y1), (22.0, 8.0, 26.0, 12.0));
        assert_eq!(b.center(), [24.0, 10.0]);
        let big = FrameSize { width: 96, height: 96 };
        let b = BBox::from_world((24.0, 10.0), (4.0, 4.0), (48.0, 48.0), big);
        assert_eq!(b.center(), [48.0, 20.0]);
        let clipped = BBox::from_world((1.0, 1.0), (4.0, 4.0), (48.0, 48.0), FrameSize::DEFAULT);
        assert_eq!((clipped.x0, clipped.y0), (0.0, 0.0));
    }

    #[test]
    fn sprites_fill_their_box_and_discs_cut_corners() {
        let mut f = Frame::new(FrameSize::DEFAULT);
        let bg = Rgb([1, 2, 3]);
        let red = Rgb([255, 0, 0]);
        let b = BBox {
            x0: 10.0,
            y0: 10.0,
            x1: 14.0,
            y1: 14.0,
        };
        f.fill(bg);
        f.draw(
            &b,
            Sprite {
                color: red,
                shape: Shape::Disc,
            },
        );
        assert_eq!(f.pixel(11, 11), red);
        assert_eq!(f.pixel(10, 10), bg, "corner cut");
        assert_eq!(f.pixel(14, 12), bg, "right edge exclusive");
        assert_eq!(f.pixel(0, 47), bg);
    }
}
