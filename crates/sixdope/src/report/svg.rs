//! Minimal SVG charts (line plots and histograms) for the self-contained HTML report.
//!
//! Written by hand rather than with `plotters`: plotters needs a font backend (system fonts via
//! fontconfig, or a bundled TTF) to lay out axis labels, while SVG `<text>` elements are laid out
//! by the browser, so a few dozen lines give crisp, dependency-free, inline charts.

use std::fmt::Write;

/// One named polyline of a [`LinePlot`].
pub struct Series {
    /// Legend label.
    pub label: String,
    /// CSS colour.
    pub color: &'static str,
    /// `(x, y)` samples; non-finite values break the line.
    pub points: Vec<(f64, f64)>,
}

/// A line chart with axes, ticks and a legend.
pub struct LinePlot {
    /// Title above the chart.
    pub title: String,
    /// X-axis label (with unit).
    pub x_label: String,
    /// Y-axis label (with unit).
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Fixed y range; derived from the data when `None`.
    pub y_range: Option<(f64, f64)>,
}

const W: f64 = 560.0;
const H: f64 = 260.0;
const L: f64 = 60.0;
const R: f64 = 20.0;
const T: f64 = 30.0;
const B: f64 = 45.0;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 50 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1000.0 || v.abs() < 0.01 {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn frame(out: &mut String, title: &str, x_label: &str, y_label: &str) {
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" height="{H}" font-family="sans-serif" font-size="11">"#
    );
    let _ = write!(
        out,
        r#"<rect width="{W}" height="{H}" fill="white"/><text x="{}" y="18" text-anchor="middle" font-size="13" font-weight="bold">{}</text>"#,
        W / 2.0,
        esc(title)
    );
    let _ = write!(
        out,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text><text transform="translate(14,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
        L + (W - L - R) / 2.0,
        H - 8.0,
        esc(x_label),
        T + (H - T - B) / 2.0,
        esc(y_label)
    );
}

fn axes(out: &mut String, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) {
    let sx = |x: f64| L + (x - x0) / (x1 - x0) * (W - L - R);
    let sy = |y: f64| H - B - (y - y0) / (y1 - y0) * (H - T - B);
    for t in nice_ticks(x0, x1, 6) {
        let _ = write!(
            out,
            r##"<line x1="{0:.1}" y1="{1}" x2="{0:.1}" y2="{2}" stroke="#eee"/><text x="{0:.1}" y="{3}" text-anchor="middle">{4}</text>"##,
            sx(t),
            T,
            H - B,
            H - B + 14.0,
            fmt_tick(t)
        );
    }
    for t in nice_ticks(y0, y1, 5) {
        let _ = write!(
            out,
            r##"<line x1="{1}" y1="{0:.1}" x2="{2}" y2="{0:.1}" stroke="#eee"/><text x="{3}" y="{4:.1}" text-anchor="end">{5}</text>"##,
            sy(t),
            L,
            W - R,
            L - 4.0,
            sy(t) + 4.0,
            fmt_tick(t)
        );
    }
    let _ = write!(
        out,
        r##"<rect x="{L}" y="{T}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        W - L - R,
        H - T - B
    );
}

fn range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = vals
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return None;
    }
    if hi - lo < 1e-12 {
        return Some((lo - 0.5, hi + 0.5));
    }
    Some((lo, hi))
}

impl LinePlot {
    /// Renders the chart as an inline `<svg>` element.
    pub fn to_svg(&self) -> String {
        let mut out = String::new();
        frame(&mut out, &self.title, &self.x_label, &self.y_label);
        let all = || self.series.iter().flat_map(|s| s.points.iter());
        let xr = range(all().map(|p| p.0)).unwrap_or((0.0, 1.0));
        let yr = self
            .y_range
            .or_else(|| {
                range(all().map(|p| p.1)).map(|(a, b)| {
                    let pad = (b - a) * 0.05;
                    (a - pad, b + pad)
                })
            })
            .unwrap_or((0.0, 1.0));
        axes(&mut out, xr, yr);
        let sx = |x: f64| L + (x - xr.0) / (xr.1 - xr.0) * (W - L - R);
        let sy = |y: f64| H - B - (y.clamp(yr.0, yr.1) - yr.0) / (yr.1 - yr.0) * (H - T - B);
        // The legend goes on top of the curves, on a white box so that it stays readable.
        let mut legend = format!(
            r##"<rect x="{}" y="{}" width="104" height="{}" fill="white" fill-opacity="0.85" stroke="#ccc"/>"##,
            W - R - 114.0,
            T + 2.0,
            14.0 * self.series.len() as f64 + 6.0
        );
        for (k, s) in self.series.iter().enumerate() {
            let mut d = String::new();
            let mut pen_down = false;
            for &(x, y) in &s.points {
                if !(x.is_finite() && y.is_finite()) {
                    pen_down = false;
                    continue;
                }
                let _ = write!(
                    d,
                    "{}{:.1},{:.1} ",
                    if pen_down { "L" } else { "M" },
                    sx(x),
                    sy(y)
                );
                pen_down = true;
            }
            let _ = write!(
                out,
                r#"<path d="{d}" fill="none" stroke="{}" stroke-width="1.5"/>"#,
                s.color
            );
            let ly = T + 12.0 + 14.0 * k as f64;
            let _ = write!(
                legend,
                r#"<line x1="{0}" y1="{1}" x2="{2}" y2="{1}" stroke="{3}" stroke-width="2"/><text x="{4}" y="{5}">{6}</text>"#,
                W - R - 110.0,
                ly,
                W - R - 92.0,
                s.color,
                W - R - 88.0,
                ly + 4.0,
                esc(&s.label)
            );
        }
        if !self.series.is_empty() {
            out.push_str(&legend);
        }
        out.push_str("</svg>");
        out
    }
}

/// A histogram of `values` with `bins` equal bins over their range, as an inline `<svg>`.
pub fn histogram_svg(title: &str, x_label: &str, values: &[f64], bins: usize) -> String {
    let mut out = String::new();
    frame(&mut out, title, x_label, "frames");
    let bins = bins.max(1);
    let (lo, hi) = range(values.iter().copied()).unwrap_or((0.0, 1.0));
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for v in values.iter().filter(|v| v.is_finite()) {
        let b = (((v - lo) / width) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let cmax = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    axes(&mut out, (lo, hi), (0.0, cmax * 1.05));
    let sx = |x: f64| L + (x - lo) / (hi - lo) * (W - L - R);
    let sy = |y: f64| H - B - y / (cmax * 1.05) * (H - T - B);
    for (i, c) in counts.iter().enumerate() {
        let x0 = sx(lo + width * i as f64);
        let x1 = sx(lo + width * (i + 1) as f64);
        let _ = write!(
            out,
            r##"<rect class="bar" x="{x0:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#4a7ebb"/>"##,
            sy(*c as f64),
            (x1 - x0 - 1.0).max(0.5),
            H - B - sy(*c as f64)
        );
    }
    out.push_str("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_plot_has_one_path_per_series_and_breaks_on_nan() {
        let p = LinePlot {
            title: "t<1>".into(),
            x_label: "frame".into(),
            y_label: "m".into(),
            series: vec![
                Series {
                    label: "x".into(),
                    color: "red",
                    points: vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)],
                },
                Series {
                    label: "y".into(),
                    color: "blue",
                    points: vec![(0.0, 0.0), (2.0, 1.0)],
                },
            ],
            y_range: None,
        };
        let s = p.to_svg();
        assert_eq!(s.matches("<path").count(), 2);
        assert!(s.contains("t&lt;1&gt;"));
        // The NaN splits the first line into two moves.
        let first = s.split("<path d=\"").nth(1).expect("path");
        assert_eq!(first.split('"').next().expect("d").matches('M').count(), 2);
    }

    #[test]
    fn histogram_counts_every_value() {
        let s = histogram_svg("ms", "ms", &[1.0, 2.0, 2.0, 3.0, f64::NAN], 3);
        assert_eq!(s.matches("class=\"bar\"").count(), 3);
        let t = nice_ticks(0.0, 1.0, 5);
        assert_eq!(t.len(), 6);
        assert!((t[1] - 0.2).abs() < 1e-12 && (t[5] - 1.0).abs() < 1e-12);
    }
}
