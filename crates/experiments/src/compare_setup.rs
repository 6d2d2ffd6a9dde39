//! What a comparison is made of before it runs, and what a sharded one becomes after: its runs
//! (every method's defaults with the flags that apply to it), its reference method, its seeds'
//! role (`seeds.json`), and the merge of its part folders.

use std::path::{Path, PathBuf};

use serde_json::{Map, Value};
use train::run_dir;
use train::seeds::{SeedRole, TUNING_SEEDS};
use train::{Method, TrainConfig};

use crate::compare::{self, CompareSpec, FolderConfig, Shard};
use crate::error::ExperimentError;

/// The methods named in `--methods`, each once, in order.
pub fn methods(names: &[String]) -> Result<Vec<Method>, ExperimentError> {
    if names.is_empty() {
        return Err(ExperimentError::invalid("--methods", "", "is empty"));
    }
    let mut methods: Vec<Method> = Vec::new();
    for m in names {
        let m: Method = m.trim().parse()?;
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    Ok(methods)
}

/// The runs of the comparison, methods × seeds: each method's defaults on `env` with every
/// flag of `flags` that applies to it (by leaf name, [`TrainConfig::overlay`]), on one thread.
/// A flag that applies to none of the methods is refused.
pub fn runs(
    env: &str,
    methods: &[Method],
    seeds: usize,
    first_seed: u64,
    flags: &Map<String, Value>,
) -> Result<Vec<TrainConfig>, ExperimentError> {
    train::bounds::check_seeds(seeds, first_seed)?;
    let mut applied = std::collections::BTreeSet::new();
    let mut configs = Vec::new();
    for &m in methods {
        for k in 0..seeds {
            let mut c = TrainConfig::defaults(env, m)?;
            c.run.seed = first_seed + k as u64;
            c.run.threads = 1;
            applied.extend(c.overlay(flags, false)?);
            c.apply_flag_dependent_defaults(flags)?;
            c.validate()?;
            configs.push(c);
        }
    }
    if let Some(k) = flags.keys().find(|k| !applied.contains(*k)) {
        return Err(ExperimentError::NotApplicable {
            flag: train::config::flag_of(k),
            methods: methods
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(","),
        });
    }
    Ok(configs)
}

/// The reference method: `named` (which must be compared), or bpg if it is compared.
pub fn reference(
    named: Option<&str>,
    methods: &[Method],
) -> Result<Option<Method>, ExperimentError> {
    let Some(r) = named else {
        return Ok(methods.contains(&Method::Bpg).then_some(Method::Bpg));
    };
    let m: Method = r
        .trim()
        .parse()
        .map_err(|e| ExperimentError::invalid("--reference", r, e))?;
    if !methods.contains(&m) {
        let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
        return Err(ExperimentError::invalid(
            "--reference",
            m,
            format!("not among --methods {}", names.join(",")),
        ));
    }
    Ok(Some(m))
}

/// The seeds' role: derived from the seeds, or as `named` says, which must agree (evaluation
/// on seeds that overlap the tuning seeds, or tuning on seeds outside them, is refused). The seeds are checked first (`--seeds`, `--first-seed`).
pub fn seed_role(
    first_seed: u64,
    seeds: usize,
    named: Option<&str>,
) -> Result<SeedRole, ExperimentError> {
    train::bounds::check_seeds(seeds, first_seed)?;
    let derived = SeedRole::of(first_seed, seeds as u64);
    let Some(r) = named else {
        return Ok(derived);
    };
    let r: SeedRole = r.parse()?;
    if r == SeedRole::Tuning && derived == SeedRole::Evaluation {
        return Err(ExperimentError::invalid(
            "--seed-role",
            "tuning",
            format!(
                "seeds {}..{} are outside the tuning seeds {}..{}; tune on seeds inside them",
                first_seed,
                first_seed + seeds as u64,
                TUNING_SEEDS.start,
                TUNING_SEEDS.end
            ),
        ));
    }
    if r == SeedRole::Evaluation && derived == SeedRole::Tuning {
        return Err(ExperimentError::invalid(
            "--seed-role",
            "evaluation",
            format!(
                "seeds {}..{} overlap the tuning seeds {}..{}; use --first-seed {} or later",
                first_seed,
                first_seed + seeds as u64,
                TUNING_SEEDS.start,
                TUNING_SEEDS.end,
                TUNING_SEEDS.end
            ),
        ));
    }
    Ok(r)
}

/// `seeds.json` (which seeds the comparison ran and what they are for) and the same note in
/// `compare.md`, after its command line.
pub fn write_seeds(dir: &Path, role: SeedRole, spec: &CompareSpec) -> Result<(), ExperimentError> {
    let first = spec.runs.iter().map(|c| c.run.seed).min().unwrap_or(0);
    let last = spec.runs.iter().map(|c| c.run.seed).max().unwrap_or(0);
    run_dir::write_json(
        &dir.join("seeds.json"),
        &serde_json::json!({
            "role": role.name(),
            "first_seed": first,
            "seeds": last - first + 1,
            "tuning_seeds": [TUNING_SEEDS.start, TUNING_SEEDS.end],
        }),
    )?;
    let note = format!(
        "Seeds {first}–{last}: {} seeds (defaults were tuned on seeds inside {}–{}).\n\n",
        role.name(),
        TUNING_SEEDS.start,
        TUNING_SEEDS.end - 1
    );
    let path = dir.join("compare.md");
    let md =
        std::fs::read_to_string(&path).map_err(|e| ExperimentError::io("cannot read", &path, e))?;
    // after the heading and the command line
    let md = match md.match_indices("\n\n").nth(1) {
        Some((i, _)) => format!("{}{note}{}", &md[..i + 2], &md[i + 2..]),
        None => format!("{md}\n{note}"),
    };
    run_dir::write_atomic(&path, md.as_bytes())?;
    Ok(())
}

/// What a merge wrote.
#[derive(Debug, Clone)]
pub struct Merged {
    /// The comparison's Markdown table.
    pub markdown: String,
    pub runs: usize,
}

/// Merge the part folders of a sharded comparison into `out`: the same files a single process
/// would have written, the per-run files included. A transaction: every part and run summary
/// is checked first, the merged folder is built under a temporary name beside `out`
/// ([`train::durable::staging_dir`]) and put in place in one rename at the end (with `force`,
/// in place of the old folder, none of whose files stay). On any failure, or a kill, `out` is
/// as it was; a temporary folder left by a killed merge is removed by the next one.
pub fn merge(parts: &[PathBuf], out: &Path, force: bool) -> Result<Merged, ExperimentError> {
    let out_abs = std::fs::canonicalize(out).ok();
    for p in parts {
        if out_abs.is_some() && std::fs::canonicalize(p).ok() == out_abs {
            return Err(ExperimentError::Merge(format!(
                "--out {} is one of the parts; merge into another folder",
                out.display()
            )));
        }
    }
    let _lock = train::run_lock::RunLock::acquire(out)?;
    if out.exists() && !force {
        // what a new folder would be refused for, before anything is read or written
        run_dir::prepare(out, false, &[])?;
    }
    let (spec, results) = compare::load_parts(parts)?;
    let cfg = FolderConfig {
        shard: Shard::ALL,
        spec,
    };
    train::durable::remove_stale_staging(out)?;
    let staged = train::durable::staging_dir(out)?;
    let built = build_merged(parts, &staged, &cfg, &results);
    let built = built.and_then(|m| {
        train::durable::swap_in(&staged, out)?;
        Ok(m)
    });
    if built.is_err() && staged.exists() {
        let _ = std::fs::remove_dir_all(&staged);
    }
    built
}

/// The merged comparison of `parts` written into the new folder `out`.
fn build_merged(
    parts: &[PathBuf],
    out: &Path,
    cfg: &FolderConfig,
    results: &[compare::RunResult],
) -> Result<Merged, ExperimentError> {
    compare::open_folder(out, cfg, false, false)?;
    for p in parts {
        let runs = p.join(compare::RUNS);
        let read = |e| ExperimentError::io("read", &runs, e);
        for e in std::fs::read_dir(&runs).map_err(read)? {
            let e = e.map_err(read)?;
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.ends_with(".json")
                && !name.ends_with(".checkpoint.json")
                && !name.starts_with('.')
            {
                let to = out.join(compare::RUNS).join(&*name);
                std::fs::copy(e.path(), &to)
                    .map_err(|err| ExperimentError::io("copy to", &to, err))?;
            }
        }
    }
    let markdown = compare::write_outputs(out, &cfg.spec, results)?;
    let role = if cfg
        .spec
        .runs
        .iter()
        .any(|c| TUNING_SEEDS.contains(&c.run.seed))
    {
        SeedRole::Tuning
    } else {
        SeedRole::Evaluation
    };
    write_seeds(out, role, &cfg.spec)?;
    Ok(Merged {
        markdown,
        runs: results.len(),
    })
}
