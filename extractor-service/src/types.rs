//! What every stage of the extractor hands to the next: detections in pixel coordinates.

use orla_envs::{BBox, GoldObject};

/// One object found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Centre `[x, y]` in pixels of the frame (pixel `i` covers `[i, i+1)`).
    pub center: [f32; 2],
    /// Box in pixels; its centre need not equal `center` (the detector predicts both).
    pub bbox: BBox,
    /// Object type (a k-means cluster index), or `None` before types are fitted.
    pub type_id: Option<u8>,
    /// Confidence in `[0, 1]`.
    pub score: f32,
}

impl Detection {
    /// `gold` as an expert labels an object: its centre and box, no type, score 1.
    pub fn untyped(gold: &GoldObject) -> Self {
        Self {
            center: gold.center,
            bbox: gold.bbox,
            type_id: None,
            score: 1.0,
        }
    }
}

/// The most frequent colour of an RGB u8 frame (HWC): the background in every orla domain, where
/// objects are small sprites on a fixed background. Ties go to the smallest colour value; an
/// empty or partial-pixel tail is ignored (an empty frame gives black).
pub fn dominant_color(pixels: &[u8]) -> [u8; 3] {
    // Counted run by run: a frame is mostly long runs of the background, so the map sees a few
    // hundred updates rather than one per pixel (it was ~5% of a serial ORLA run, perf).
    let mut counts: std::collections::HashMap<[u8; 3], u32> = std::collections::HashMap::new();
    let mut px = pixels.chunks_exact(3).map(|p| [p[0], p[1], p[2]]);
    if let Some(first) = px.next() {
        let (mut run, mut len) = (first, 1u32);
        for c in px {
            if c == run {
                len += 1;
            } else {
                *counts.entry(run).or_insert(0) += len;
                (run, len) = (c, 1);
            }
        }
        *counts.entry(run).or_insert(0) += len;
    }
    counts
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
        .map_or([0; 3], |(c, _)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dominant_color_is_the_mode() {
        let mut px = vec![10u8; 30]; // ten pixels of (10, 10, 10)
        px[..6].copy_from_slice(&[1, 2, 3, 1, 2, 3]);
        assert_eq!(dominant_color(&px), [10, 10, 10]);
        assert_eq!(dominant_color(&[]), [0, 0, 0]);
        assert_eq!(dominant_color(&[5, 5, 5, 4, 4, 4, 9]), [4, 4, 4]);
        // Runs split by other colours still add up: 3 of (7,7,7) in two runs beat 2 of (1,1,1).
        assert_eq!(
            dominant_color(&[7, 7, 7, 1, 1, 1, 7, 7, 7, 1, 1, 1, 7, 7, 7]),
            [7, 7, 7]
        );
        assert_eq!(dominant_color(&[9, 9, 9]), [9, 9, 9]);
    }
}
