//! The plots of a comparison: learning curves (median evaluation return with its interquartile
//! band) and the performance profile (share of runs that reached the threshold within r
//! rollouts), as SVG, plus the profile as CSV.
//!
//! Both share an x-axis that ends where the last run reached the threshold or stopped (or at
//! `--x-max`), optionally logarithmic; ticks are whole numbers at 1-2-5 steps, the grid is
//! light and has no minor lines, and the threshold line is labelled. Text uses only attributes
//! that librsvg and browsers render alike (no `dominant-baseline`).

use std::path::Path;

use plotters::coord::ranged1d::{KeyPointHint, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::compare::RunResult;
use crate::error::ExperimentError;
use train::config::Method;
use train::stats::{median, quantile};
use train::trainer::CurvePoint;

/// How the x-axis (learning rollouts) is drawn.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PlotSettings {
    /// Right end of the axis [default: where the last run reached the threshold or stopped].
    pub x_max: Option<f64>,
    /// Logarithmic x-axis (from 1 rollout).
    pub log_x: bool,
}

impl PlotSettings {
    /// Right end of the axis for these runs.
    pub fn x_end(&self, results: &[RunResult]) -> f64 {
        let auto = results.iter().map(|r| r.end_rollouts()).max().unwrap_or(1);
        self.x_max
            .unwrap_or(auto as f64)
            .max(if self.log_x { 2.0 } else { 1.0 })
    }

    /// The left end: 0, or 1 on a log axis.
    pub fn x_start(&self) -> f64 {
        if self.log_x {
            1.0
        } else {
            0.0
        }
    }

    fn axis_value(&self, x: f64) -> f64 {
        if self.log_x {
            x.max(1.0).log10()
        } else {
            x
        }
    }
}

/// An x-axis in axis units (rollouts, or log10 rollouts) whose ticks sit at whole rollout
/// counts (1-2-5 steps) and are labelled as such.
#[derive(Clone)]
struct RolloutAxis {
    inner: RangedCoordf64,
    ticks: Vec<f64>,
    log: bool,
}

impl RolloutAxis {
    fn new(s: &PlotSettings, x_end: f64) -> Self {
        let (lo, hi) = (s.axis_value(s.x_start()), s.axis_value(x_end));
        let ticks: Vec<f64> = if s.log_x {
            let mut t = Vec::new();
            let mut p = 1.0;
            while p <= x_end {
                for m in [1.0, 2.0, 5.0] {
                    if m * p <= x_end {
                        t.push(m * p);
                    }
                }
                p *= 10.0;
            }
            t
        } else {
            let step = nice_step(x_end / 6.0).max(1.0);
            (0..)
                .map(|k| k as f64 * step)
                .take_while(|&v| v <= x_end + 1e-9)
                .collect()
        };
        RolloutAxis {
            inner: (lo..hi).into(),
            ticks: ticks.into_iter().map(|v| s.axis_value(v)).collect(),
            log: s.log_x,
        }
    }
}

/// The smallest 1, 2 or 5 × 10^k at least `raw`.
fn nice_step(raw: f64) -> f64 {
    if raw <= 0.0 || !raw.is_finite() {
        return 1.0;
    }
    let p = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * p >= raw {
            return m * p;
        }
    }
    10.0 * p
}

impl Ranged for RolloutAxis {
    type FormatOption = plotters::coord::ranged1d::NoDefaultFormatting;
    type ValueType = f64;
    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }
    fn key_points<Hint: KeyPointHint>(&self, _hint: Hint) -> Vec<f64> {
        self.ticks.clone()
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

impl ValueFormatter<f64> for RolloutAxis {
    fn format_ext(&self, v: &f64) -> String {
        let x = if self.log { 10f64.powf(*v) } else { *v };
        format!("{:.0}", x)
    }
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x8c, 0x56, 0x4b),
];
const GRID: RGBColor = RGBColor(0xe4, 0xe4, 0xe4);
/// Size of a plot, and the width of the panel on its right that holds the legend and the
/// threshold's label (outside the data, so they never hide a curve).
const WIDTH: u32 = 1000;
const HEIGHT: u32 = 560;
const PANEL: u32 = 150;

/// The legend in the side panel: one line sample and name per method, in the plot's colours,
/// from the top, moved below the threshold label at pixel row `avoid` if they would meet.
fn side_legend<DB: DrawingBackend>(
    side: &DrawingArea<DB, plotters::coord::Shift>,
    names: &[&str],
    avoid: Option<i32>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let row = 22;
    let mut top = 60;
    let bottom = top + row * names.len() as i32;
    if let Some(y) = avoid {
        if y + 12 > top - 12 && y - 12 < bottom {
            top = y + 24;
        }
    }
    for (i, name) in names.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let y = top + row * i as i32;
        side.draw(&PathElement::new(vec![(6, y), (30, y)], c.stroke_width(2)))?;
        side.draw(&Text::new(
            name.to_string(),
            (36, y - 8),
            ("sans-serif", 14).into_font().color(&BLACK),
        ))?;
    }
    Ok(())
}

fn methods_of(results: &[RunResult]) -> Vec<Method> {
    let mut methods: Vec<Method> = Vec::new();
    for r in results {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    methods
}

/// The evaluation return of a run after `x` rollouts: the last evaluation at or before `x`
/// (a run that stopped keeps its last value).
fn value_at(curve: &[CurvePoint], x: f64) -> Option<f64> {
    curve
        .iter()
        .take_while(|p| p.rollouts as f64 <= x)
        .last()
        .map(|p| p.eval_return)
}

/// Points (rollouts, 25th percentile, median, 75th percentile) of one method's curve.
pub type Band = Vec<(f64, f64, f64, f64)>;

/// Median learning curve per method with its interquartile band, at `points + 1` abscissae
/// evenly spaced on the axis of `s` up to `x_end`.
pub fn curves(
    results: &[RunResult],
    points: usize,
    s: &PlotSettings,
    x_end: f64,
) -> Vec<(Method, Band)> {
    let (lo, hi) = (s.axis_value(s.x_start()), s.axis_value(x_end));
    methods_of(results)
        .into_iter()
        .map(|m| {
            let rs: Vec<&RunResult> = results.iter().filter(|r| r.method == m).collect();
            let pts = (0..=points)
                .filter_map(|i| {
                    let t = lo + (hi - lo) * i as f64 / points as f64;
                    let x = if s.log_x { 10f64.powf(t) } else { t };
                    let vals: Vec<f64> = rs.iter().filter_map(|r| value_at(&r.curve, x)).collect();
                    Some((
                        x,
                        quantile(&vals, 0.25)?,
                        median(&vals)?,
                        quantile(&vals, 0.75)?,
                    ))
                })
                .collect();
            (m, pts)
        })
        .collect()
}

fn y_label(v: f64, span: f64) -> String {
    if span >= 20.0 {
        format!("{v:.0}")
    } else if span >= 2.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn plot_err(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> ExperimentError + '_ {
    move |e| ExperimentError::Plot {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// `learning_curves.svg`: median evaluation return against learning rollouts with the
/// interquartile band per method, and the labelled threshold as a dashed line.
pub fn curves_svg(
    results: &[RunResult],
    path: &Path,
    title: &str,
    threshold: f64,
    s: &PlotSettings,
) -> Result<(), ExperimentError> {
    let err = plot_err(path);
    let x_end = s.x_end(results);
    let data = curves(results, 300, s, x_end);
    let mut ymin = threshold;
    let mut ymax = threshold;
    for (_, pts) in &data {
        for &(_, lo, _, hi) in pts {
            ymin = ymin.min(lo);
            ymax = ymax.max(hi);
        }
    }
    let span = (ymax - ymin).max(1e-9);
    let pad = 0.05 * span;
    let axis = RolloutAxis::new(s, x_end);
    let (a0, a1) = (s.axis_value(s.x_start()), s.axis_value(x_end));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (plot, side) = root.split_horizontally(WIDTH - PANEL);
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(axis, (ymin - pad)..(ymax + pad))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID.stroke_width(1))
            .y_labels(8)
            .y_label_formatter(&|v| y_label(*v, span))
            .x_desc(if s.log_x {
                "learning rollouts (log scale)"
            } else {
                "learning rollouts"
            })
            .y_desc("evaluation return (median, interquartile band)")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, (_, pts)) in data.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let mut band: Vec<(f64, f64)> = pts.iter().map(|p| (s.axis_value(p.0), p.3)).collect();
            band.extend(pts.iter().rev().map(|p| (s.axis_value(p.0), p.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.15).filled())))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (s.axis_value(p.0), p.2)),
                    c.stroke_width(2),
                ))
                .map_err(|e| err(&e))?;
        }
        let n = 80;
        let dashes = (0..n).step_by(2).map(|k| {
            let a = a0 + (a1 - a0) * k as f64 / n as f64;
            let b = a0 + (a1 - a0) * (k + 1) as f64 / n as f64;
            PathElement::new(vec![(a, threshold), (b, threshold)], BLACK.stroke_width(1))
        });
        chart.draw_series(dashes).map_err(|e| err(&e))?;
        // the threshold's label sits in the side panel, level with its line
        let (_, ty) = chart.backend_coord(&(a1, threshold));
        side.draw(&Text::new(
            format!("threshold {threshold}"),
            (6, ty - 7),
            ("sans-serif", 13).into_font().color(&BLACK),
        ))
        .map_err(|e| err(&e))?;
        let names: Vec<&str> = data.iter().map(|(m, _)| m.name()).collect();
        side_legend(&side, &names, Some(ty)).map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(train::run_dir::write_atomic(path, svg.as_bytes())?)
}

/// A profile as steps `(rollouts, share reached)`.
type Steps = Vec<(f64, f64)>;

/// Per method: the profile's steps `(rollouts, share)` from the axis start to `x_end`.
fn profile_steps(
    results: &[RunResult],
    budget: usize,
    s: &PlotSettings,
    x_end: f64,
) -> Result<Vec<(Method, Steps)>, ExperimentError> {
    let level = rl_stats::censor_level(budget);
    methods_of(results)
        .into_iter()
        .map(|m| {
            let v: Vec<f64> = results
                .iter()
                .filter(|r| r.method == m)
                .map(|r| r.stat_value(budget))
                .collect();
            let mut steps = vec![(
                s.x_start(),
                rl_stats::profile::fraction_within(&v, level, s.x_start()),
            )];
            for (x, f) in rl_stats::profile::profile_steps(&v, level)? {
                if x > s.x_start() && x <= x_end {
                    steps.push((x, f));
                }
            }
            if steps.last().map(|p| p.0) != Some(x_end) {
                steps.push((x_end, rl_stats::profile::fraction_within(&v, level, x_end)));
            }
            Ok((m, steps))
        })
        .collect()
}

/// `profile.csv`: `method,rollouts,share_reached`, one row where each method's profile steps
/// (the share of its runs that reached the threshold within that many rollouts), from the
/// axis start to its end.
pub fn profile_csv(
    results: &[RunResult],
    budget: usize,
    s: &PlotSettings,
) -> Result<String, ExperimentError> {
    let mut out = String::from("method,rollouts,share_reached\n");
    for (m, steps) in profile_steps(results, budget, s, s.x_end(results))? {
        for (x, f) in steps {
            out.push_str(&format!("{m},{x},{f}\n"));
        }
    }
    Ok(out)
}

/// `profile.svg`: the performance profile, one step line per method.
pub fn profile_svg(
    results: &[RunResult],
    budget: usize,
    path: &Path,
    title: &str,
    s: &PlotSettings,
) -> Result<(), ExperimentError> {
    let err = plot_err(path);
    let x_end = s.x_end(results);
    let data = profile_steps(results, budget, s, x_end)?;
    let axis = RolloutAxis::new(s, x_end);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (plot, side) = root.split_horizontally(WIDTH - PANEL);
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 20))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(axis, -0.02f64..1.02)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID.stroke_width(1))
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.1}"))
            .x_desc(if s.log_x {
                "learning rollouts r (log scale)"
            } else {
                "learning rollouts r"
            })
            .y_desc("share of runs that reached the threshold")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(|e| err(&e))?;
        for (i, (_, steps)) in data.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let mut line: Vec<(f64, f64)> = Vec::new();
            for (k, &(x, f)) in steps.iter().enumerate() {
                if k > 0 {
                    line.push((s.axis_value(x), steps[k - 1].1));
                }
                line.push((s.axis_value(x), f));
            }
            chart
                .draw_series(LineSeries::new(line, c.stroke_width(2)))
                .map_err(|e| err(&e))?;
        }
        let names: Vec<&str> = data.iter().map(|(m, _)| m.name()).collect();
        side_legend(&side, &names, None).map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(train::run_dir::write_atomic(path, svg.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compare::tests::result;

    #[test]
    fn axis_ends_at_the_last_run_and_ticks_are_whole_numbers() {
        let rs = vec![
            result(Method::Bpg, 0, Some(40), 200),
            result(Method::Bpg, 1, Some(80), 200),
        ];
        let s = PlotSettings::default();
        assert_eq!(s.x_end(&rs), 80.0);
        let over = PlotSettings {
            x_max: Some(150.0),
            ..s
        };
        assert_eq!(over.x_end(&rs), 150.0);
        let a = RolloutAxis::new(&s, 80.0);
        assert_eq!(a.ticks, vec![0.0, 20.0, 40.0, 60.0, 80.0]);
        assert!(a
            .ticks
            .iter()
            .all(|t| a.format_ext(t).parse::<u64>().is_ok()));
        let log = PlotSettings { log_x: true, ..s };
        let a = RolloutAxis::new(&log, 250.0);
        let labels: Vec<String> = a.ticks.iter().map(|t| a.format_ext(t)).collect();
        assert_eq!(labels, ["1", "2", "5", "10", "20", "50", "100", "200"]);
        assert_eq!(nice_step(13.3), 20.0);
        assert_eq!(nice_step(0.3), 0.5);
    }

    #[test]
    fn curves_carry_the_last_value_and_band_orders() {
        let rs = vec![
            result(Method::Bpg, 0, Some(40), 100),
            result(Method::Bpg, 1, Some(80), 100),
        ];
        let s = PlotSettings::default();
        let c = curves(&rs, 10, &s, 100.0);
        let pts = &c[0].1;
        assert_eq!(pts[0], (0.0, 0.0, 0.0, 0.0));
        // at x = 50: run 0 is at 1.0, run 1 still at 0.0
        let p = pts[5];
        assert_eq!(p.0, 50.0);
        assert!(p.1 <= p.2 && p.2 <= p.3 && (p.2 - 0.5).abs() < 1e-12);
        assert_eq!(pts[10].2, 1.0);
    }

    #[test]
    fn profile_steps_up_to_the_share_reached() {
        let rs = vec![
            result(Method::Mc, 0, Some(30), 100),
            result(Method::Mc, 1, None, 100),
            result(Method::Mc, 2, Some(10), 100),
            result(Method::Mc, 3, Some(30), 100),
        ];
        let csv = profile_csv(&rs, 100, &PlotSettings::default()).unwrap();
        assert_eq!(
            csv,
            "method,rollouts,share_reached\nmc,0,0\nmc,10,0.25\nmc,30,0.75\nmc,100,0.75\n"
        );
    }
}
