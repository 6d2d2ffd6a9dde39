//! `compare`: many (method, seed) runs of one task in one process, in parallel, and their
//! aggregation into `compare.csv`, `compare.md` and `learning_curves.svg`.
//!
//! Each run is single-threaded and deterministic, and runs are distributed over a pool, so the
//! results of every (method, seed) do not depend on the thread count. A run that never reaches the
//! threshold counts as its budget in the order statistics and is flagged (`reached = false`).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use plotters::prelude::*;
use rayon::prelude::*;

use train::stats::{median, quantile};
use train::{Method, TrainConfig};

use crate::error::ExperimentError;
use train::task::Task;
use train::trainer::{CurvePoint, NoObserver, RunEnd, Summary, Trainer};

/// One finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    pub method: Method,
    pub seed: u64,
    pub summary: Summary,
    pub curve: Vec<CurvePoint>,
    pub interrupted: bool,
}

impl RunResult {
    /// Rollouts to threshold, or the budget if never reached.
    pub fn rollouts_or_budget(&self) -> usize {
        self.summary
            .rollouts_to_threshold
            .unwrap_or(self.summary.budget)
    }
}

/// Run every configuration (each on one thread) over a pool of `threads`; `done` is called
/// after each run. Results come back in the order of `configs`.
pub fn run_all(
    configs: &[TrainConfig],
    task: &dyn Task,
    threads: usize,
    done: &(dyn Fn(&RunResult) + Sync),
    stop: &AtomicBool,
) -> Result<Vec<RunResult>, ExperimentError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| ExperimentError::invalid("--threads", threads, e))?;
    let out: Vec<Result<RunResult, ExperimentError>> = pool.install(|| {
        configs
            .par_iter()
            .map(|c| {
                let mut c = c.clone();
                c.threads = 1;
                let mut t = Trainer::new(c.clone(), task)?;
                let end = t.run(&mut NoObserver, stop)?;
                let r = RunResult {
                    method: c.method,
                    seed: c.seed,
                    summary: t.summary(),
                    curve: t.state().curve.clone(),
                    interrupted: end == RunEnd::Interrupted,
                };
                done(&r);
                Ok(r)
            })
            .collect()
    });
    out.into_iter().collect()
}

/// Aggregates of one method.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodRow {
    pub method: Method,
    pub runs: usize,
    pub reached: usize,
    /// Median and quartiles of rollouts-to-threshold (budget for runs that never reached it).
    pub median: f64,
    pub q25: f64,
    pub q75: f64,
    /// The median counts runs that never reached the threshold (a lower bound then).
    pub median_censored: bool,
    /// Median divided by bpg's median.
    pub ratio_to_bpg: Option<f64>,
    pub median_final_return: f64,
    pub median_rollouts: f64,
}

/// Per-method aggregates, in the order methods first appear.
pub fn aggregate(results: &[RunResult]) -> Vec<MethodRow> {
    let mut methods: Vec<Method> = Vec::new();
    for r in results {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    let mut rows: Vec<MethodRow> = methods
        .iter()
        .map(|&m| {
            let rs: Vec<&RunResult> = results.iter().filter(|r| r.method == m).collect();
            let rtt: Vec<f64> = rs.iter().map(|r| r.rollouts_or_budget() as f64).collect();
            let reached = rs.iter().filter(|r| r.summary.reached).count();
            let med = median(&rtt).unwrap_or(f64::NAN);
            // censored if the median is not below every unreached run's budget
            let censored = rs
                .iter()
                .any(|r| !r.summary.reached && (r.summary.budget as f64) <= med);
            let finals: Vec<f64> = rs
                .iter()
                .filter_map(|r| r.summary.final_eval_return)
                .collect();
            let used: Vec<f64> = rs.iter().map(|r| r.summary.rollouts as f64).collect();
            MethodRow {
                method: m,
                runs: rs.len(),
                reached,
                median: med,
                q25: quantile(&rtt, 0.25).unwrap_or(f64::NAN),
                q75: quantile(&rtt, 0.75).unwrap_or(f64::NAN),
                median_censored: censored,
                ratio_to_bpg: None,
                median_final_return: median(&finals).unwrap_or(f64::NAN),
                median_rollouts: median(&used).unwrap_or(f64::NAN),
            }
        })
        .collect();
    if let Some(bpg) = rows
        .iter()
        .find(|r| r.method == Method::Bpg)
        .map(|r| r.median)
    {
        for r in &mut rows {
            if bpg > 0.0 {
                r.ratio_to_bpg = Some(r.median / bpg);
            }
        }
    }
    rows
}

/// `compare.csv`: `method,seed,rollouts_to_threshold,reached,final_eval_return,rollouts`.
pub fn compare_csv(results: &[RunResult]) -> String {
    let mut s =
        String::from("method,seed,rollouts_to_threshold,reached,final_eval_return,rollouts\n");
    for r in results {
        s.push_str(&format!(
            "{},{},{},{},{},{}\n",
            r.method,
            r.seed,
            r.rollouts_or_budget(),
            r.summary.reached,
            r.summary
                .final_eval_return
                .map(|v| v.to_string())
                .unwrap_or_default(),
            r.summary.rollouts
        ));
    }
    s
}

/// `compare.md`: one table row per method.
pub fn compare_md(
    rows: &[MethodRow],
    env: &str,
    threshold: f64,
    budget: usize,
    command: &str,
) -> String {
    let mut s = format!(
        "# {env}: rollouts to an evaluation return of {threshold}\n\n\
         Command: `{command}`\n\n\
         Budget {budget} learning rollouts per run; a run that never reaches the threshold counts as its \
         budget (flagged: `≥` marks a median that includes such runs). IQR = interquartile range \
         (25th–75th percentile).\n\n\
         | method | runs | reached | median rollouts to threshold | IQR | ratio to bpg | median final eval return |\n\
         |---|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        let flag = if r.median_censored { "≥ " } else { "" };
        let ratio = r
            .ratio_to_bpg
            .map(|v| format!("{v:.2}"))
            .unwrap_or_else(|| "–".into());
        s.push_str(&format!(
            "| {} | {} | {}/{} ({:.0}%) | {flag}{:.0} | {:.0}–{:.0} | {ratio} | {:.2} |\n",
            r.method,
            r.runs,
            r.reached,
            r.runs,
            100.0 * r.reached as f64 / r.runs.max(1) as f64,
            r.median,
            r.q25,
            r.q75,
            r.median_final_return
        ));
    }
    s
}

/// The evaluation return of a run after `x` rollouts: the last evaluation at or before `x`
/// (a run that stopped early keeps its last value).
fn value_at(curve: &[CurvePoint], x: f64) -> Option<f64> {
    curve
        .iter()
        .take_while(|p| p.rollouts as f64 <= x)
        .last()
        .map(|p| p.eval_return)
}

/// Points (rollouts, 25th percentile, median, 75th percentile) of one method's curve.
pub type Band = Vec<(f64, f64, f64, f64)>;

/// Median learning curve per method with its interquartile band.
pub fn curves(results: &[RunResult], points: usize) -> Vec<(Method, Band)> {
    let xmax = results.iter().map(|r| r.summary.budget).max().unwrap_or(1) as f64;
    let mut methods: Vec<Method> = Vec::new();
    for r in results {
        if !methods.contains(&r.method) {
            methods.push(r.method);
        }
    }
    methods
        .into_iter()
        .map(|m| {
            let rs: Vec<&RunResult> = results.iter().filter(|r| r.method == m).collect();
            let pts = (0..=points)
                .filter_map(|i| {
                    let x = xmax * i as f64 / points as f64;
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

/// `learning_curves.svg`: median evaluation return against rollouts with the IQR band, and the
/// threshold as a dashed line.
pub fn curves_svg(
    results: &[RunResult],
    path: &Path,
    title: &str,
    threshold: f64,
) -> Result<(), ExperimentError> {
    let plot_err = |e: &dyn std::fmt::Display| ExperimentError::Plot {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let data = curves(results, 200);
    let xmax = results.iter().map(|r| r.summary.budget).max().unwrap_or(1) as f64;
    let mut ymin = threshold;
    let mut ymax = threshold;
    for (_, pts) in &data {
        for &(_, lo, _, hi) in pts {
            ymin = ymin.min(lo);
            ymax = ymax.max(hi);
        }
    }
    let pad = 0.05 * (ymax - ymin).max(1e-9);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..xmax, (ymin - pad)..(ymax + pad))
            .map_err(|e| plot_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("learning rollouts")
            .y_desc("evaluation return (median, IQR band)")
            .draw()
            .map_err(|e| plot_err(&e))?;
        let colours = [
            RGBColor(0xd6, 0x27, 0x28),
            RGBColor(0x1f, 0x77, 0xb4),
            RGBColor(0x2c, 0xa0, 0x2c),
            RGBColor(0x94, 0x67, 0xbd),
            RGBColor(0xff, 0x7f, 0x0e),
            RGBColor(0x8c, 0x56, 0x4b),
        ];
        for (i, (m, pts)) in data.iter().enumerate() {
            let c = colours[i % colours.len()];
            let mut band: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.3)).collect();
            band.extend(pts.iter().rev().map(|p| (p.0, p.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.18).filled())))
                .map_err(|e| plot_err(&e))?;
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.0, p.2)),
                    c.stroke_width(2),
                ))
                .map_err(|e| plot_err(&e))?
                .label(m.name())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        // threshold, dashed
        let n = 60;
        let dashes = (0..n).step_by(2).map(|k| {
            let a = xmax * k as f64 / n as f64;
            let b = xmax * (k + 1) as f64 / n as f64;
            PathElement::new(vec![(a, threshold), (b, threshold)], BLACK.stroke_width(1))
        });
        chart.draw_series(dashes).map_err(|e| plot_err(&e))?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| plot_err(&e))?;
        root.present().map_err(|e| plot_err(&e))?;
    }
    Ok(train::run_dir::write_atomic(path, svg.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use train::Exploration;

    fn result(method: Method, seed: u64, rtt: Option<usize>, budget: usize) -> RunResult {
        RunResult {
            method,
            seed,
            summary: Summary {
                env: "pendulum".into(),
                method,
                exploration: Exploration::Parameter,
                seed,
                rollouts: rtt.unwrap_or(budget),
                env_steps: 0,
                iterations: 0,
                eval_episodes: 0,
                eval_env_steps: 0,
                final_eval_return: Some(1.0),
                best_eval_return: Some(1.0),
                threshold: 950.0,
                rollouts_to_threshold: rtt,
                reached: rtt.is_some(),
                budget,
                diverged_episodes: 0,
                active_picks: 0,
                finished: true,
                wall_seconds: 0.0,
            },
            curve: vec![
                CurvePoint {
                    rollouts: 0,
                    env_steps: 0,
                    eval_return: 0.0,
                    eval_starts: 0,
                    bq_variance: None,
                },
                CurvePoint {
                    rollouts: rtt.unwrap_or(budget),
                    env_steps: 0,
                    eval_return: 1.0,
                    eval_starts: 0,
                    bq_variance: None,
                },
            ],
            interrupted: false,
        }
    }

    #[test]
    fn unreached_runs_count_as_budget_and_ratios_use_bpg() {
        let rs = vec![
            result(Method::Bpg, 0, Some(40), 100),
            result(Method::Bpg, 1, Some(60), 100),
            result(Method::Bpg, 2, None, 100),
            result(Method::OffBpg, 0, Some(10), 100),
            result(Method::OffBpg, 1, Some(20), 100),
            result(Method::OffBpg, 2, Some(30), 100),
        ];
        let rows = aggregate(&rs);
        let bpg = &rows[0];
        assert_eq!(
            (bpg.median, bpg.q25, bpg.q75, bpg.reached),
            (60.0, 50.0, 80.0, 2)
        );
        assert!(!bpg.median_censored);
        let off = &rows[1];
        assert_eq!(off.median, 20.0);
        assert!((off.ratio_to_bpg.unwrap() - 20.0 / 60.0).abs() < 1e-12);
        let csv = compare_csv(&rs);
        assert!(csv.lines().nth(3).unwrap().starts_with("bpg,2,100,false,"));
        let md = compare_md(&rows, "pendulum", 950.0, 100, "offbpg compare");
        assert!(
            md.contains("| off-bpg | 3 | 3/3 (100%) | 20 | 15–25 | 0.33 |"),
            "{md}"
        );
        // censoring flag when most runs fail
        let rows = aggregate(&[
            result(Method::Mc, 0, None, 50),
            result(Method::Mc, 1, None, 50),
            result(Method::Mc, 2, Some(5), 50),
        ]);
        assert!(rows[0].median_censored);
    }

    #[test]
    fn curves_carry_the_last_value_and_band_orders() {
        let rs = vec![
            result(Method::Bpg, 0, Some(40), 100),
            result(Method::Bpg, 1, Some(80), 100),
        ];
        let c = curves(&rs, 10);
        let pts = &c[0].1;
        assert_eq!(pts[0], (0.0, 0.0, 0.0, 0.0));
        // at x = 50: run 0 is at 1.0, run 1 still at 0.0
        let p = pts[5];
        assert_eq!(p.0, 50.0);
        assert!(p.1 <= p.2 && p.2 <= p.3 && (p.2 - 0.5).abs() < 1e-12);
        assert_eq!(pts[10].2, 1.0);
    }
}
