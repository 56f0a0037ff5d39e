//! PNG figures of a run's masks (like the paper's Figure 3): heatmaps of
//! agents × dimensions for s->r and a->r, and the masks' evolution over the
//! training snapshots.
//!
//! Text is rasterised by plotters' pure-Rust `ab_glyph` backend from a TrueType
//! font read at run time: `$MACCA_FONT` if set, else DejaVu Sans or Liberation
//! Sans at their usual system paths (Debian's `fonts-dejavu-core`). Without
//! any font the figures are drawn without text and [`PlotFiles::font`] is
//! `None`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;

use crate::fit::{MaskReport, Snapshot};
use crate::CausalError;

const FONT_CANDIDATES: [&str; 6] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
];
const FAMILY: &str = "sans-serif";

static FONT: OnceLock<Option<PathBuf>> = OnceLock::new();

/// Registers a font with plotters once; the path used, if any.
pub fn font() -> Option<PathBuf> {
    FONT.get_or_init(|| {
        let env = std::env::var_os("MACCA_FONT").map(PathBuf::from);
        let candidates = env.into_iter().chain(FONT_CANDIDATES.iter().map(PathBuf::from));
        for p in candidates {
            if let Ok(bytes) = std::fs::read(&p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FAMILY, FontStyle::Normal, bytes).is_ok() {
                    return Some(p);
                }
            }
        }
        None
    })
    .clone()
}

/// The figures written by [`plot_run`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlotFiles {
    pub files: Vec<PathBuf>,
    /// The font the text was drawn with (`None`: no text).
    pub font: Option<PathBuf>,
}

/// Yellow (0) through green-blue to dark blue (1), as the paper's Figure 3
/// (blue: high probability of a causal edge).
fn colour(v: f64) -> RGBColor {
    const STOPS: [(f64, [f64; 3]); 5] = [
        (0.0, [255.0, 255.0, 204.0]),
        (0.25, [199.0, 233.0, 180.0]),
        (0.5, [65.0, 182.0, 196.0]),
        (0.75, [34.0, 94.0, 168.0]),
        (1.0, [8.0, 29.0, 88.0]),
    ];
    let v = if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 };
    for w in STOPS.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if v <= b {
            let t = (v - a) / (b - a);
            let c = |k: usize| (ca[k] + t * (cb[k] - ca[k])).round() as u8;
            return RGBColor(c(0), c(1), c(2));
        }
    }
    RGBColor(8, 29, 88)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn err(path: &Path, e: impl std::fmt::Display) -> CausalError {
    CausalError::Internal(format!("{}: cannot draw: {e}", path.display()))
}

struct Painter<'a, 'b> {
    area: &'b Area<'a>,
    path: &'b Path,
    text: bool,
}

impl Painter<'_, '_> {
    fn rect(&self, (x0, y0): (i32, i32), (x1, y1): (i32, i32), c: RGBColor, filled: bool) -> Result<(), CausalError> {
        let style = if filled { c.filled() } else { c.stroke_width(1) };
        self.area
            .draw(&Rectangle::new([(x0, y0), (x1, y1)], style))
            .map_err(|e| err(self.path, e))
    }

    fn text(
        &self,
        s: &str,
        pos: (i32, i32),
        size: f64,
        anchor: Pos,
        rotate: bool,
        c: RGBColor,
    ) -> Result<(), CausalError> {
        if !self.text {
            return Ok(());
        }
        let mut font = (FAMILY, size).into_font();
        if rotate {
            font = font.transform(FontTransform::Rotate270);
        }
        let style = TextStyle::from(font).color(&c).pos(anchor);
        self.area
            .draw(&Text::new(s.to_string(), pos, style))
            .map_err(|e| err(self.path, e))
    }

    /// One grid of cells `rows` at `(x, y)`; cells `>= h` get a black frame.
    fn grid(
        &self,
        rows: &[Vec<f64>],
        (x, y): (i32, i32),
        (cw, ch): (i32, i32),
        h: f64,
        values: bool,
    ) -> Result<(), CausalError> {
        for (i, row) in rows.iter().enumerate() {
            for (k, &v) in row.iter().enumerate() {
                let x0 = x + k as i32 * cw;
                let y0 = y + i as i32 * ch;
                self.rect((x0, y0), (x0 + cw, y0 + ch), colour(v), true)?;
                if v >= h {
                    self.rect((x0 + 1, y0 + 1), (x0 + cw - 1, y0 + ch - 1), BLACK, false)?;
                }
                if values {
                    let c = if v > 0.45 { WHITE } else { BLACK };
                    let p = Pos::new(HPos::Center, VPos::Center);
                    self.text(&format!("{v:.2}"), (x0 + cw / 2, y0 + ch / 2), 11.0, p, false, c)?;
                }
            }
        }
        Ok(())
    }

    /// `agent i` to the left of row `i` of a grid whose top-left corner is `(left, top)`.
    fn agent_labels(&self, (left, top): (i32, i32), ch: i32, n: i32, size: f64) -> Result<(), CausalError> {
        for i in 0..n {
            let y = top + i * ch + ch / 2;
            let pos = Pos::new(HPos::Right, VPos::Center);
            self.text(&format!("agent {i}"), (left - 8, y), size, pos, false, BLACK)?;
        }
        Ok(())
    }

    /// Column names, rotated, under column `k`'s centre `x_of(k)`.
    fn column_labels(&self, cols: &[String], x_of: impl Fn(i32) -> i32, y: i32, size: f64) -> Result<(), CausalError> {
        for (k, name) in cols.iter().enumerate() {
            let pos = Pos::new(HPos::Right, VPos::Center);
            self.text(name, (x_of(k as i32), y), size, pos, true, BLACK)?;
        }
        Ok(())
    }

    fn colour_bar(&self, (x, y): (i32, i32), height: i32, h: f64) -> Result<(), CausalError> {
        let steps = 50;
        for s in 0..steps {
            let v = 1.0 - s as f64 / (steps - 1) as f64;
            let y0 = y + s * height / steps;
            let y1 = y + (s + 1) * height / steps;
            self.rect((x, y0), (x + 16, y1), colour(v), true)?;
        }
        self.rect((x, y), (x + 16, y + height), BLACK, false)?;
        let left = Pos::new(HPos::Left, VPos::Center);
        for v in [0.0, 0.5, 1.0] {
            let yy = y + ((1.0 - v) * height as f64) as i32;
            self.text(&format!("{v:.1}"), (x + 20, yy), 12.0, left, false, BLACK)?;
        }
        let yh = y + ((1.0 - h) * height as f64) as i32;
        let red = RGBColor(200, 0, 0);
        self.rect((x - 3, yh), (x + 19, yh + 1), red, true)?;
        let right = Pos::new(HPos::Right, VPos::Center);
        self.text(&format!("h {h}"), (x - 5, yh), 11.0, right, false, red)
    }
}

fn label_width(labels: &[String]) -> i32 {
    labels.iter().map(|l| l.chars().count()).max().unwrap_or(1) as i32 * 6 + 16
}

/// A heatmap of per-agent masks `rows` `[N][D]` with column names `cols`.
fn heatmap(path: &Path, title: &str, rows: &[Vec<f64>], cols: &[String], h: f64) -> Result<(), CausalError> {
    let text = font().is_some();
    let d = cols.len().max(1) as i32;
    let n = rows.len().max(1) as i32;
    let cw = (1200 / d).clamp(14, 48);
    let ch = 36;
    let left = 80;
    let top = 56;
    let labels_h = label_width(cols);
    let width = (left + d * cw + 130).max(left + 9 * title.chars().count() as i32 + 20) as u32;
    let height = (top + n * ch + labels_h + 20) as u32;
    let backend = BitMapBackend::new(path, (width, height));
    let area = backend.into_drawing_area();
    area.fill(&WHITE).map_err(|e| err(path, e))?;
    let p = Painter {
        area: &area,
        path,
        text,
    };
    p.text(
        title,
        (left, 18),
        16.0,
        Pos::new(HPos::Left, VPos::Center),
        false,
        BLACK,
    )?;
    p.text(
        "mean soft mask over the dataset; framed: >= h (a causal parent)",
        (left, 38),
        12.0,
        Pos::new(HPos::Left, VPos::Center),
        false,
        RGBColor(80, 80, 80),
    )?;
    p.grid(rows, (left, top), (cw, ch), h, cw >= 34)?;
    p.agent_labels((left, top), ch, rows.len() as i32, 13.0)?;
    p.column_labels(cols, |k| left + k * cw + cw / 2, top + n * ch + 6, 11.0)?;
    p.colour_bar((left + d * cw + 50, top), n * ch, h)?;
    area.present().map_err(|e| err(path, e))
}

/// Panels of the mean soft masks (state | action) at up to 6 snapshots.
fn evolution(path: &Path, m: &MaskReport) -> Result<(), CausalError> {
    let text = font().is_some();
    let snaps: Vec<&Snapshot> = {
        let k = m.snapshots.len();
        let want = k.min(6);
        let mut idx: Vec<usize> = (0..want).map(|j| j * (k - 1) / (want - 1).max(1)).collect();
        idx.dedup();
        idx.into_iter().map(|j| &m.snapshots[j]).collect()
    };
    let ds = m.state_features.len() as i32;
    let da = m.action_features.len() as i32;
    let n = m.state_to_reward.soft.len().max(1) as i32;
    let gap = 16;
    let cw = (1200 / (ds + da).max(1)).clamp(12, 40);
    let ch = 22;
    let left = 80;
    let top = 50;
    let panel_h = n * ch + 34;
    let cols: Vec<String> = m.state_features.iter().chain(&m.action_features).cloned().collect();
    let labels_h = label_width(&cols);
    let width = (left + (ds + da) * cw + gap + 130).max(480) as u32;
    let height = (top + snaps.len() as i32 * panel_h + labels_h + 10) as u32;
    let backend = BitMapBackend::new(path, (width, height));
    let area = backend.into_drawing_area();
    area.fill(&WHITE).map_err(|e| err(path, e))?;
    let p = Painter {
        area: &area,
        path,
        text,
    };
    p.text(
        &format!(
            "mask evolution over training ({} graph): state -> reward | action -> reward",
            m.graph.name()
        ),
        (left, 18),
        16.0,
        Pos::new(HPos::Left, VPos::Center),
        false,
        BLACK,
    )?;
    let lc = Pos::new(HPos::Left, VPos::Center);
    for (j, s) in snaps.iter().enumerate() {
        let y = top + j as i32 * panel_h;
        p.text(
            &format!("step {}: rho_sr {:.3}, rho_ar {:.3}", s.step, s.rho_sr, s.rho_ar),
            (left, y + 9),
            12.0,
            lc,
            false,
            RGBColor(60, 60, 60),
        )?;
        let gy = y + 20;
        p.grid(&s.state_to_reward, (left, gy), (cw, ch), m.threshold, false)?;
        p.grid(
            &s.action_to_reward,
            (left + ds * cw + gap, gy),
            (cw, ch),
            m.threshold,
            false,
        )?;
        p.agent_labels((left, gy), ch, n, 11.0)?;
    }
    let base = top + snaps.len() as i32 * panel_h - 10;
    let x_of = |k: i32| left + k * cw + cw / 2 + if k >= ds { gap } else { 0 };
    p.column_labels(&cols, x_of, base + 4, 10.0)?;
    p.colour_bar((left + (ds + da) * cw + gap + 50, top + 20), 3 * ch, m.threshold)?;
    area.present().map_err(|e| err(path, e))
}

/// Writes `state_to_reward.png`, `action_to_reward.png` and, when the report
/// has snapshots (a `macca causal fit` run), `mask_evolution.png` for the run in
/// `run` into `out`.
pub fn plot_run(run: &Path, out: &Path) -> Result<PlotFiles, CausalError> {
    let m = MaskReport::load(run)?;
    std::fs::create_dir_all(out).map_err(|e| CausalError::io(out, e))?;
    let mut files = vec![out.join("state_to_reward.png"), out.join("action_to_reward.png")];
    let origin = if m.env.is_empty() {
        String::new()
    } else {
        format!(" ({} {})", m.env, m.tier)
    };
    heatmap(
        &files[0],
        &format!("state -> reward masks{origin}, rho_sr {:.3}", m.rho_sr),
        &m.state_to_reward.soft,
        &m.state_features,
        m.threshold,
    )?;
    heatmap(
        &files[1],
        &format!("action -> reward masks{origin}, rho_ar {:.3}", m.rho_ar),
        &m.action_to_reward.soft,
        &m.action_features,
        m.threshold,
    )?;
    // A learner's causal model (reward mode `macca`) keeps no snapshots: no evolution.
    if !m.snapshots.is_empty() {
        files.push(out.join("mask_evolution.png"));
        evolution(&files[2], &m)?;
    }
    Ok(PlotFiles { files, font: font() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_scale_runs_from_yellow_to_blue() {
        assert_eq!(colour(0.0), RGBColor(255, 255, 204));
        assert_eq!(colour(1.0), RGBColor(8, 29, 88));
        assert_eq!(colour(f64::NAN), colour(0.0));
        assert_eq!(colour(7.0), colour(1.0));
    }
}
