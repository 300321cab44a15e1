//! The report's figures as SVG, written by hand (no plotting or font dependency: the viewer draws
//! the text): normalised score against frames, one line per cell with its 95% band over seeds;
//! Navigation's goal-coverage maps, one grid per cell shaded by the fraction of seeds whose final
//! policy reaches each goal cell; and plain measured curves on labelled axes (`orla bench scale`).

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
        polyline(&mut s, b.points.iter().map(|p| (x(p.0), y(p.1))), color);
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

/// One measured curve of [`lines_svg`]: `(x, y)` points in x order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend's label.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

/// An SVG of `series` as lines with a dot at each point, on linear axes from 0 to a round number
/// above the largest value, five labelled ticks each, titled `title`.
pub fn lines_svg(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    let (w, h, left, top, pw, ph) = (900.0, 440.0, 70.0, 36.0, 560.0, 340.0);
    let all = || series.iter().flat_map(|s| s.points.iter());
    let x_max = round_up(all().map(|p| p.0).fold(0.0, f64::max));
    let y_max = round_up(all().map(|p| p.1).fold(0.0, f64::max));
    let x = |v: f64| left + pw * v / x_max;
    let y = |v: f64| top + ph * (1.0 - v / y_max);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="{w}" height="{h}" fill="white"/>"#
    );
    let _ = write!(s, r#"<text x="{left}" y="20" font-size="14">{}</text>"#, escape(title));
    let (bottom, right) = (top + ph, left + pw);
    let _ = write!(
        s,
        r##"<line x1="{left}" y1="{bottom}" x2="{right}" y2="{bottom}" stroke="#333"/><line x1="{left}" y1="{top}" x2="{left}" y2="{bottom}" stroke="#333"/>"##
    );
    for k in 0..=5 {
        let (xv, yv) = (x_max * k as f64 / 5.0, y_max * k as f64 / 5.0);
        let _ = write!(
            s,
            r##"<line x1="{0}" y1="{bottom}" x2="{0}" y2="{1}" stroke="#333"/><text x="{0}" y="{2}" text-anchor="middle">{3}</text>"##,
            x(xv),
            bottom + 5.0,
            bottom + 18.0,
            tick(xv)
        );
        let _ = write!(
            s,
            r##"<line x1="{0}" y1="{1}" x2="{left}" y2="{1}" stroke="#333"/><line x1="{left}" y1="{1}" x2="{right}" y2="{1}" stroke="#eee"/><text x="{2}" y="{3}" text-anchor="end">{4}</text>"##,
            left - 5.0,
            y(yv),
            left - 8.0,
            y(yv) + 4.0,
            tick(yv)
        );
    }
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text><text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#,
        left + pw / 2.0,
        bottom + 36.0,
        escape(x_label),
        top + ph / 2.0,
        top + ph / 2.0,
        escape(y_label)
    );
    for (k, line) in series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        polyline(&mut s, line.points.iter().map(|p| (x(p.0), y(p.1))), color);
        for p in &line.points {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{color}"/>"#,
                x(p.0),
                y(p.1)
            );
        }
        let ly = top + 14.0 + 18.0 * k as f64;
        let _ = write!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="3"/><text x="{}" y="{}">{}</text>"#,
            right + 30.0,
            right + 50.0,
            right + 56.0,
            ly + 4.0,
            escape(&line.label)
        );
    }
    s.push_str("</svg>\n");
    s
}

/// The smallest of 1, 2, 2.5, 5 times a power of ten that is at least `v` (1 when `v` is not
/// positive), so that five ticks fall on round numbers.
fn round_up(v: f64) -> f64 {
    if v.is_nan() || v <= 0.0 || v.is_infinite() {
        return 1.0;
    }
    let p = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|c| *c >= v * (1.0 - 1e-12))
        .unwrap_or(10.0 * p)
}

fn tick(v: f64) -> String {
    if v == v.round() {
        format!("{v:.0}")
    } else {
        format!("{v:.2}").trim_end_matches('0').to_string()
    }
}

/// Append a 2-px line through `points` (SVG coordinates).
fn polyline(s: &mut String, points: impl Iterator<Item = (f64, f64)>, color: &str) {
    let pts: Vec<String> = points.map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
    let _ = write!(
        s,
        r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"/>"#,
        pts.join(" ")
    );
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

    #[test]
    fn a_line_figure_has_a_line_and_a_dot_per_point_on_round_axes() {
        let series = vec![
            Series {
                label: "orla".into(),
                points: vec![(2.0, 1.0), (4.0, 2.5), (32.0, 37.0)],
            },
            Series {
                label: "PyTorch".into(),
                points: vec![(2.0, 3.0)],
            },
        ];
        let svg = lines_svg("GAT <update>", "nodes", "ms", &series);
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 4);
        assert!(svg.contains("GAT &lt;update&gt;"));
        // x runs to 50 (the round number above 32), y to 50 (above 37): ticks at tenths of each.
        assert!(svg.contains(">50</text>") && svg.contains(">40</text>") && svg.contains(">10</text>"));
        assert_eq!(round_up(0.0), 1.0);
        assert_eq!(round_up(3.2), 5.0);
        assert_eq!(round_up(200.0), 200.0);
        assert!((round_up(0.021) - 0.025).abs() < 1e-12);
        assert_eq!(tick(0.5), "0.5");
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
