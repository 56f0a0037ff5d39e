//! Learning curves (PNG): normalised score (or return, when the dataset has no
//! reference scores) against update rounds; several seeds as thin lines and
//! their mean as a thick one; several methods as panels side by side on one
//! scale.

use std::path::Path;

use macca_learn::EvalRow;
use plotters::prelude::*;

use crate::ReportError;

fn value(r: &EvalRow) -> f64 {
    r.score.unwrap_or(r.ret)
}

/// One panel's curves (one per seed), as (x, y) points.
type Curves = Vec<Vec<(f64, f64)>>;

fn xy(curves: &[&[EvalRow]]) -> Curves {
    curves
        .iter()
        .map(|c| c.iter().map(|r| (r.round as f64, value(r))).collect())
        .collect()
}

fn y_desc(methods: &[(&str, &[&[EvalRow]])]) -> &'static str {
    let scored = methods
        .iter()
        .flat_map(|m| m.1.iter().copied().flatten())
        .all(|r| r.score.is_some());
    if scored {
        "normalised score"
    } else {
        "return"
    }
}

/// Draws `curves` (one per seed) into `path` with `title`.
pub fn learning_curve(path: &Path, title: &str, curves: &[&[EvalRow]]) -> Result<(), ReportError> {
    let y = y_desc(&[(title, curves)]);
    panels(
        path,
        (800, 500),
        &[Panel {
            title,
            curves: xy(curves),
            y,
            fixed: None,
        }],
        "update rounds",
        true,
    )
}

/// Draws one panel per method, side by side on a common scale: `(title, seeds' curves)`.
pub fn side_by_side(path: &Path, methods: &[(&str, &[&[EvalRow]])]) -> Result<(), ReportError> {
    let y = y_desc(methods);
    let list: Vec<Panel> = methods
        .iter()
        .map(|(title, c)| Panel {
            title,
            curves: xy(c),
            y,
            fixed: None,
        })
        .collect();
    panels(path, (520 * methods.len() as u32, 420), &list, "update rounds", true)
}

/// One panel of [`xy_panels`]: its title, y axis name, points and y range
/// (`None`: the points' own).
pub(crate) type XyPanel<'a> = (&'a str, &'a str, &'a [(f64, f64)], Option<(f64, f64)>);

/// Draws curves of (x, y) points side by side, each panel on its own y scale
/// (a behaviour run's win rate on [0, 1] and its return, say).
pub fn xy_panels(path: &Path, x: &str, list: &[XyPanel]) -> Result<(), ReportError> {
    let list: Vec<Panel> = list
        .iter()
        .map(|&(title, y, pts, fixed)| Panel {
            title,
            curves: vec![pts.to_vec()],
            y,
            fixed,
        })
        .collect();
    panels(path, (680 * list.len() as u32, 460), &list, x, false)
}

/// One panel: its title, its curves, its y axis's name and a fixed y range.
struct Panel<'a> {
    title: &'a str,
    curves: Curves,
    y: &'a str,
    fixed: Option<(f64, f64)>,
}

/// The y range of `pts` (a flat series gets ±1) and the padding around it.
fn y_range<'a>(pts: impl Iterator<Item = &'a (f64, f64)>) -> (f64, f64, f64) {
    let (mut lo, mut hi) = pts.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if hi - lo < 1e-9 {
        lo -= 1.0;
        hi += 1.0;
    }
    (lo, hi, 0.05 * (hi - lo))
}

/// Draws `list` side by side against `x_desc`; `shared`: one y scale for all.
fn panels(path: &Path, size: (u32, u32), list: &[Panel], x_desc: &str, shared: bool) -> Result<(), ReportError> {
    let err = |e: &dyn std::fmt::Display| ReportError::Write(format!("{}: cannot write: {e}", path.display()));
    let all = || list.iter().flat_map(|m| m.curves.iter().flatten());
    if all().next().is_none() {
        return Err(ReportError::BadInput(format!(
            "{}: no evaluations to plot",
            path.display()
        )));
    }
    let x_max = all().map(|p| p.0).fold(1.0, f64::max);
    let common = y_range(all());
    // plotters picks the format from the extension, which the temporary keeps.
    let tmp = macca_data::store::temporary_for(path);
    let text = macca_causal::plot::font().is_some();
    let drawn = (|| -> Result<(), ReportError> {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let areas = root.split_evenly((1, list.len()));
        for (panel, area) in list.iter().zip(&areas) {
            let (title, curves) = (panel.title, &panel.curves);
            let (lo, hi, pad) = match panel.fixed {
                Some((lo, hi)) => (lo, hi, 0.05 * (hi - lo)),
                None if shared || curves.iter().all(Vec::is_empty) => common,
                None => y_range(curves.iter().flatten()),
            };
            let mut b = ChartBuilder::on(area);
            b.margin(15);
            if text {
                b.caption(title, ("sans-serif", 22))
                    .x_label_area_size(40)
                    .y_label_area_size(60);
            }
            let mut chart = b
                .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
                .map_err(|e| err(&e))?;
            if text {
                chart
                    .configure_mesh()
                    .x_desc(x_desc)
                    .y_desc(panel.y)
                    .x_label_formatter(&|x| format!("{x:.0}"))
                    .y_label_formatter(&|y| {
                        if hi - lo <= 2.0 {
                            format!("{y:.2}")
                        } else {
                            format!("{y:.0}")
                        }
                    })
                    .draw()
                    .map_err(|e| err(&e))?;
            } else {
                chart.configure_mesh().disable_mesh().draw().map_err(|e| err(&e))?;
            }
            // One seed: a thick line; several: thin ones and their mean thick.
            let thin = if curves.len() > 1 {
                BLUE.mix(0.35).stroke_width(1)
            } else {
                BLUE.stroke_width(3)
            };
            for c in curves.iter() {
                chart
                    .draw_series(LineSeries::new(c.iter().copied(), thin))
                    .map_err(|e| err(&e))?;
            }
            if curves.len() > 1 {
                let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
                let mean: Vec<(f64, f64)> = (0..len)
                    .map(|k| {
                        let x = curves[0][k].0;
                        (x, curves.iter().map(|c| c[k].1).sum::<f64>() / curves.len() as f64)
                    })
                    .collect();
                chart
                    .draw_series(LineSeries::new(mean, BLUE.stroke_width(3)))
                    .map_err(|e| err(&e))?;
            }
        }
        root.present().map_err(|e| err(&e))
    })();
    match drawn.and_then(|()| macca_data::store::sync_and_rename(&tmp, path).map_err(|e| err(&e))) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Writes one figure per cell of `table` into `dir` (`ROW_COLUMN.png`).
pub fn table_curves(dir: &Path, table: &crate::cells::Table) -> Result<usize, ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| ReportError::Write(format!("{}: cannot write: {e}", dir.display())))?;
    for (stem, title, curves) in &table.curves {
        let refs: Vec<&[EvalRow]> = curves.iter().map(|c| c.as_slice()).collect();
        learning_curve(&dir.join(format!("{stem}.png")), title, &refs)?;
    }
    Ok(table.curves.len())
}
