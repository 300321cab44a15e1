//! What every stage of the extractor hands to the next: detections in pixel coordinates.

use orla_envs::BBox;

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
