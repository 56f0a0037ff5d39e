//! Learning curves (PNG): normalised score (or return, when the dataset has no
//! reference scores) against update rounds; several seeds as thin lines and
//! their mean as a thick one.

use std::path::Path;

use plotters::prelude::*;

use crate::run::EvalRow;
use crate::LearnError;

fn value(r: &EvalRow) -> f64 {
    r.score.unwrap_or(r.ret)
}

/// Draws `curves` (one per seed) into `path` with `title`.
pub fn learning_curve(path: &Path, title: &str, curves: &[&[EvalRow]]) -> Result<(), LearnError> {
    let err = |e: &dyn std::fmt::Display| LearnError::Io(format!("{}: {e}", path.display()));
    let pts: Vec<&EvalRow> = curves.iter().copied().flatten().collect();
    if pts.is_empty() {
        return Err(LearnError::BadInput(format!(
            "{}: no evaluations to plot",
            path.display()
        )));
    }
    let scored = pts.iter().all(|r| r.score.is_some());
    let x_max = pts.iter().map(|r| r.round).max().unwrap_or(1).max(1) as f64;
    let (mut lo, mut hi) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
        let v = value(r);
        (a.min(v), b.max(v))
    });
    if hi - lo < 1e-9 {
        lo -= 1.0;
        hi += 1.0;
    }
    let pad = 0.05 * (hi - lo);
    let tmp = path.with_extension("tmp.png");
    let text = macca_causal::plot::font().is_some();
    {
        let root = BitMapBackend::new(&tmp, (800, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut b = ChartBuilder::on(&root);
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
                .x_desc("update rounds")
                .y_desc(if scored { "normalised score" } else { "return" })
                .draw()
                .map_err(|e| err(&e))?;
        } else {
            chart.configure_mesh().disable_mesh().draw().map_err(|e| err(&e))?;
        }
        for c in curves {
            chart
                .draw_series(LineSeries::new(
                    c.iter().map(|r| (r.round as f64, value(r))),
                    BLUE.mix(0.35),
                ))
                .map_err(|e| err(&e))?;
        }
        if curves.len() > 1 {
            let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
            let mean: Vec<(f64, f64)> = (0..len)
                .map(|k| {
                    let x = curves[0][k].round as f64;
                    (
                        x,
                        curves.iter().map(|c| value(&c[k])).sum::<f64>() / curves.len() as f64,
                    )
                })
                .collect();
            chart
                .draw_series(LineSeries::new(mean, BLUE.stroke_width(3)))
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| err(&e))
}
