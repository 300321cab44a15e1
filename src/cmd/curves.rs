//! `orla curves`: a run's evaluation curves (frames vs normalised score per instance), as a table on
//! the terminal and as an SVG chart (no font or plotting dependency: the viewer draws the text).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use orla_learner::records::{read_jsonl, EvalRecord, Split};

/// Arguments of `orla curves`.
#[derive(Args)]
pub struct CurvesArgs {
    /// A run directory (with eval.jsonl).
    #[arg(long)]
    run: PathBuf,
    /// Where to write the SVG chart. Default: `<run>/curves.svg`.
    #[arg(long)]
    out: Option<PathBuf>,
}

struct Series {
    split: Split,
    oracle: f64,
    random: f64,
    points: Vec<(u64, f64, f64)>, // frames, mean return, normalised
}

/// Run `orla curves`.
pub fn run(a: CurvesArgs) -> Result<()> {
    let path = a.run.join("eval.jsonl");
    let records: Vec<EvalRecord> = read_jsonl(&path)?;
    let mut series: BTreeMap<String, Series> = BTreeMap::new();
    for r in records {
        let s = series.entry(r.env.clone()).or_insert_with(|| Series {
            split: r.split,
            oracle: r.oracle,
            random: r.random,
            points: Vec::new(),
        });
        s.points.push((r.frames, r.mean, r.normalised.unwrap_or(f64::NAN)));
    }
    anyhow::ensure!(!series.is_empty(), "{} has no evaluations yet", path.display());

    // The table: one row per evaluation, one column per instance (normalised score).
    let names: Vec<&String> = series.keys().collect();
    println!("normalised score (R − R_random) / (R_oracle − R_random) per instance:");
    for (i, n) in names.iter().enumerate() {
        let s = &series[*n];
        println!(
            "  [{i}] {n} ({}; oracle {:.2}, random {:.2})",
            s.split, s.oracle, s.random
        );
    }
    let mut frames: Vec<u64> = series.values().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
    frames.sort_unstable();
    frames.dedup();
    print!("{:>10}", "frames");
    for i in 0..names.len() {
        print!(" {:>7}", format!("[{i}]"));
    }
    println!();
    for f in &frames {
        print!("{f:>10}");
        for n in &names {
            match series[*n].points.iter().find(|p| p.0 == *f) {
                Some(p) => print!(" {:>7.3}", p.2),
                None => print!(" {:>7}", "-"),
            }
        }
        println!();
    }

    let out = a.out.unwrap_or_else(|| a.run.join("curves.svg"));
    std::fs::write(&out, svg(&series, *frames.last().unwrap_or(&1)))
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

fn svg(series: &BTreeMap<String, Series>, max_frames: u64) -> String {
    const COLORS: [&str; 8] = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    ];
    let (w, h, left, top, pw, ph) = (1120.0, 520.0, 70.0, 30.0, 560.0, 420.0);
    let (lo, hi) = (-0.4f64, 1.2f64);
    let x = |f: u64| left + pw * f as f64 / max_frames.max(1) as f64;
    let y = |v: f64| top + ph * (hi - v.clamp(lo, hi)) / (hi - lo);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    for (v, label) in [(0.0, "random"), (1.0, "oracle")] {
        let yy = y(v);
        let _ = write!(
            s,
            r##"<line x1="{left}" y1="{yy}" x2="{}" y2="{yy}" stroke="#999" stroke-dasharray="4 3"/>"##,
            left + pw
        );
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" fill="#666">{label}</text>"##,
            left + pw + 4.0,
            yy + 4.0
        );
    }
    for k in 0..=8 {
        let v = lo + 0.2 * k as f64;
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="end">{v:.1}</text>"#,
            left - 6.0,
            y(v) + 4.0
        );
    }
    for k in 0..=5 {
        let f = max_frames as f64 * k as f64 / 5.0;
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{:.0}k</text>"#,
            x(f as u64),
            top + ph + 18.0,
            f / 1e3
        );
    }
    let _ = write!(
        s,
        r##"<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
    );
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">environment frames</text>"#,
        left + pw / 2.0,
        h - 20.0
    );
    let _ = write!(
        s,
        r#"<text x="16" y="{}" transform="rotate(-90 16 {})" text-anchor="middle">normalised score</text>"#,
        top + ph / 2.0,
        top + ph / 2.0
    );
    for (i, (name, ser)) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let dash = if ser.split == Split::Train {
            r#" stroke-dasharray="6 3""#
        } else {
            ""
        };
        let pts: Vec<String> = ser
            .points
            .iter()
            .filter(|p| p.2.is_finite())
            .map(|p| format!("{:.1},{:.1}", x(p.0), y(p.2)))
            .collect();
        let _ = write!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="2"{dash}/>"#,
            pts.join(" ")
        );
        let ly = top + 14.0 + 18.0 * i as f64;
        let _ = write!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{c}" stroke-width="2"{dash}/>"#,
            left + pw + 60.0,
            left + pw + 84.0
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="{}">{} ({})</text>"#,
            left + pw + 90.0,
            ly + 4.0,
            xml_escape(name),
            ser.split
        );
    }
    s.push_str("</svg>\n");
    s
}

fn xml_escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
