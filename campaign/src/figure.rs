//! The report's figures as SVG, written by hand (no plotting or font dependency: the viewer draws
//! the text): normalised score against frames, one line per cell with its 95% band over seeds;
//! and Navigation's goal-coverage maps, one grid per cell shaded by the fraction of seeds whose
//! final policy reaches each goal cell.

use std::fmt::Write as _;

/// One curve: `(frames, mean, lo, hi)` points in frame order.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// The legend's label.
    pub label: String,
    /// The points.
    pub points: Vec<(u64, f64, f64, f64)>,
}

const COLORS: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
];

/// An SVG of `bands` on a normalised-score axis (random at 0, oracle at 1), titled `title`.
pub fn bands_svg(title: &str, bands: &[Band]) -> String {
    let (w, h, left, top, pw, ph) = (900.0, 440.0, 60.0, 36.0, 560.0, 360.0);
    let max_frames = bands
        .iter()
        .flat_map(|b| b.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1);
    let (lo, hi) = (-0.4f64, 1.2f64);
    let x = |f: u64| left + pw * f as f64 / max_frames as f64;
    let y = |v: f64| top + ph * (hi - v.clamp(lo, hi)) / (hi - lo);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="{w}" height="{h}" fill="white"/>"#
    );
    let _ = write!(s, r#"<text x="{left}" y="20" font-size="14">{}</text>"#, escape(title));
    for (v, label) in [(0.0, "random"), (1.0, "oracle")] {
        let yy = y(v);
        let _ = write!(
            s,
            r##"<line x1="{left}" y1="{yy}" x2="{}" y2="{yy}" stroke="#999" stroke-dasharray="4 3"/><text x="{}" y="{}" fill="#666">{label}</text>"##,
            left + pw,
            left + pw + 4.0,
            yy + 4.0
        );
    }
    let _ = write!(
        s,
        r##"<line x1="{left}" y1="{}" x2="{}" y2="{}" stroke="#333"/><text x="{}" y="{}" text-anchor="middle">frames ({max_frames} at the right)</text>"##,
        top + ph,
        left + pw,
        top + ph,
        left + pw / 2.0,
        top + ph + 30.0
    );
    for (k, b) in bands.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        if b.points.is_empty() {
            continue;
        }
        let upper: Vec<String> = b
            .points
            .iter()
            .map(|p| format!("{:.1},{:.1}", x(p.0), y(p.3)))
            .collect();
        let lower: Vec<String> = b
            .points
            .iter()
            .rev()
            .map(|p| format!("{:.1},{:.1}", x(p.0), y(p.2)))
            .collect();
        let _ = write!(
            s,
            r#"<polygon points="{} {}" fill="{color}" fill-opacity="0.15" stroke="none"/>"#,
            upper.join(" "),
            lower.join(" ")
        );
        let line: Vec<String> = b
            .points
            .iter()
            .map(|p| format!("{:.1},{:.1}", x(p.0), y(p.1)))
            .collect();
        let _ = write!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"/>"#,
            line.join(" ")
        );
        let ly = top + 14.0 + 18.0 * k as f64;
        let _ = write!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="3"/><text x="{}" y="{}">{}</text>"#,
            left + pw + 60.0,
            left + pw + 80.0,
            left + pw + 86.0,
            ly + 4.0,
            escape(&b.label)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_has_one_band_and_line_per_curve_and_escapes_labels() {
        let bands = vec![
            Band {
                label: "ggat <a&b>".into(),
                points: vec![(0, 0.0, -0.1, 0.1), (100, 0.5, 0.4, 0.6)],
            },
            Band {
                label: "cnn".into(),
                points: vec![(100, 0.2, 0.1, 0.3)],
            },
        ];
        let svg = bands_svg("Column-Balls", &bands);
        assert_eq!(svg.matches("<polygon").count(), 2);
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("ggat &lt;a&amp;b&gt;"));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    }
}

/// One cell's coverage: `fractions[y * grid + x]` of seeds reaching goal `(x, y)`, `None` at the
/// start cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageGrid {
    /// The legend's label.
    pub label: String,
    /// Cells per side.
    pub grid: usize,
    /// Row-major fractions in `[0, 1]`.
    pub fractions: Vec<Option<f64>>,
    /// Seeds behind the fractions.
    pub seeds: usize,
}

/// An SVG of `maps` side by side: green where every seed reaches the goal, red where none does,
/// the start cell blue.
pub fn coverage_svg(title: &str, maps: &[CoverageGrid]) -> String {
    let (cell, gap, top) = (14.0, 24.0, 40.0);
    let side = |m: &CoverageGrid| m.grid as f64 * cell;
    let w = maps.iter().map(|m| side(m) + gap).sum::<f64>() + gap;
    let h = top + maps.iter().map(side).fold(0.0, f64::max) + 40.0;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11"><rect width="{w}" height="{h}" fill="white"/>"#
    );
    let _ = write!(s, r#"<text x="{gap}" y="18" font-size="14">{}</text>"#, escape(title));
    let mut x0 = gap;
    for m in maps {
        let _ = write!(
            s,
            r#"<text x="{x0}" y="{}">{} ({} seeds)</text>"#,
            top - 6.0,
            escape(&m.label),
            m.seeds
        );
        for (i, f) in m.fractions.iter().enumerate() {
            let (cx, cy) = ((i % m.grid) as f64, (i / m.grid) as f64);
            let fill = match f {
                None => "#3c78ff".to_string(),
                Some(f) => {
                    let f = f.clamp(0.0, 1.0);
                    let (r, g, b) = (
                        210.0 + (40.0 - 210.0) * f,
                        50.0 + (190.0 - 50.0) * f,
                        50.0 + (70.0 - 50.0) * f,
                    );
                    format!("rgb({},{},{})", r.round(), g.round(), b.round())
                }
            };
            let _ = write!(
                s,
                r#"<rect x="{}" y="{}" width="{}" height="{}" fill="{fill}"/>"#,
                x0 + cx * cell + 0.5,
                top + cy * cell + 0.5,
                cell - 1.0,
                cell - 1.0
            );
        }
        x0 += side(m) + gap;
    }
    let _ = write!(
        s,
        r#"<text x="{gap}" y="{}">green: every seed reaches the goal; red: none; blue: the start</text></svg>"#,
        h - 12.0
    );
    s
}
