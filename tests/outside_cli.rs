//! Nothing outside the folders a command is given is ever touched: symlinks planted at every
//! name `train`, `compare` and `compare merge` create beside or inside their folder are removed
//! or refused, never followed; a `--live` address in use leaves nothing behind; and a file an
//! MJCF `<include>`s is part of the model's stamp.

mod common;

use std::collections::BTreeMap;
use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};

use common::{bin, json, scratch, stderr};

/// Every entry under `dir` (not following symlinks): a file's bytes, a link's target, or a
/// folder mark.
fn walk(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let meta = std::fs::symlink_metadata(&p).unwrap();
            let v = if meta.file_type().is_symlink() {
                format!("-> {}", std::fs::read_link(&p).unwrap().display())
            } else if meta.is_dir() {
                stack.push(p.clone());
                "dir".into()
            } else {
                format!("{:?}", std::fs::read(&p).unwrap())
            };
            out.insert(p, v);
        }
    }
    out
}

/// `walk(parent)` without the entries inside `inside` (the command's own folder).
fn outside(parent: &Path, inside: &[&Path]) -> BTreeMap<PathBuf, String> {
    walk(parent)
        .into_iter()
        .filter(|(p, _)| !inside.iter().any(|i| p.starts_with(i) && p != *i))
        .collect()
}

fn train_args(out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "--quiet",
        "train",
        "--env",
        "pendulum",
        "--budget",
        "10",
        "--eval-episodes",
        "2",
        "--threads",
        "1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v.extend(["--out".to_string(), out.display().to_string()]);
    v
}

/// The victims: files and a folder elsewhere that planted links point at.
struct Victims {
    dir: PathBuf,
}

impl Victims {
    fn new(base: &Path) -> Self {
        let dir = base.join("victims");
        std::fs::create_dir_all(dir.join("folder")).unwrap();
        std::fs::write(dir.join("file.txt"), "precious\n").unwrap();
        std::fs::write(dir.join("folder/kept.txt"), "precious\n").unwrap();
        Victims { dir }
    }
    fn file(&self) -> PathBuf {
        self.dir.join("file.txt")
    }
    fn folder(&self) -> PathBuf {
        self.dir.join("folder")
    }
    fn untouched(&self, what: &str) {
        let w = walk(&self.dir);
        assert_eq!(w.len(), 3, "{what}: {w:?}");
        assert_eq!(
            std::fs::read_to_string(self.file()).unwrap(),
            "precious\n",
            "{what}"
        );
        assert_eq!(
            std::fs::read_to_string(self.folder().join("kept.txt")).unwrap(),
            "precious\n",
            "{what}"
        );
    }
}

#[test]
fn symlinks_planted_at_every_name_a_command_creates_are_never_followed() {
    let base = scratch("offbpg-outside", "links");
    let parent = base.join("sweep");
    std::fs::create_dir_all(&parent).unwrap();
    let v = Victims::new(&base);
    let run = parent.join("r");

    // the lock file's name: refused by name, nothing written anywhere
    symlink(v.file(), parent.join(".r.lock")).unwrap();
    let before = walk(&parent);
    let o = bin().args(train_args(&run, &[])).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains(".r.lock"), "{}", stderr(&o));
    assert_eq!(walk(&parent), before);
    v.untouched("lock link");
    std::fs::remove_file(parent.join(".r.lock")).unwrap();

    // a staging folder's name (a dead --force run's) and every temporary name inside the run
    // folder: removed, not followed. A finished run, forced again, then a run resumed from a
    // checkpoint made resumable.
    let o = bin()
        .args(train_args(&run, &["--keep-going"]))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    symlink(v.folder(), parent.join(".r.new-999999")).unwrap();
    for f in [
        "config.json",
        "checkpoint.json",
        "summary.json",
        "curve.csv",
    ] {
        symlink(v.file(), run.join(format!(".{f}.part"))).unwrap();
    }
    let before = outside(&parent, &[&run]);
    let o = bin()
        .args(train_args(&run, &["--keep-going", "--force"]))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut after = outside(&parent, &[&run]);
    assert!(
        !after.contains_key(&parent.join(".r.new-999999")),
        "the dead run's staging link is cleared"
    );
    after.insert(
        parent.join(".r.new-999999"),
        before[&parent.join(".r.new-999999")].clone(),
    );
    assert_eq!(after, before, "--force wrote outside its folder");
    v.untouched("--force");
    // resume: links at the temporary names inside the folder
    let mut config = json(&run.join("config.json"));
    let mut ckpt = json(&run.join("checkpoint.json"));
    config["run"]["budget"] = 15.into();
    ckpt["config"]["run"]["budget"] = 15.into();
    ckpt["state"]["finished"] = false.into();
    std::fs::write(run.join("config.json"), config.to_string()).unwrap();
    std::fs::write(run.join("checkpoint.json"), ckpt.to_string()).unwrap();
    std::fs::remove_file(run.join("episodes.mcap")).unwrap();
    for f in ["checkpoint.json", "summary.json", "curve.csv"] {
        symlink(v.file(), run.join(format!(".{f}.part"))).unwrap();
    }
    let before = outside(&parent, &[&run]);
    let o = bin()
        .args(["--quiet", "train", "--resume", run.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        outside(&parent, &[&run]),
        before,
        "--resume wrote outside its folder"
    );
    assert_eq!(json(&run.join("summary.json"))["rollouts"], 15);
    v.untouched("--resume");

    // compare and merge: the lock names, the staging names and the temporary names inside
    let cmp = parent.join("c");
    let compare = |extra: &[&str]| {
        bin()
            .args(["--quiet", "compare", "--env", "pendulum", "--methods", "mc"])
            .args(["--seeds", "2", "--budget", "10", "--eval-episodes", "2"])
            .args(["--threads", "1", "--shard", "0/1"])
            .args(extra)
            .arg("--out")
            .arg(&cmp)
            .output()
            .unwrap()
    };
    symlink(v.file(), parent.join(".c.lock")).unwrap();
    let before = walk(&parent);
    let o = compare(&[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(walk(&parent), before);
    std::fs::remove_file(parent.join(".c.lock")).unwrap();
    let o = compare(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    symlink(v.folder(), parent.join(".c.new-999999")).unwrap();
    symlink(v.file(), cmp.join(".config.json.part")).unwrap();
    let o = compare(&["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    v.untouched("compare --force");

    let merged = parent.join("m");
    symlink(v.file(), parent.join(".m.lock")).unwrap();
    let before = walk(&parent);
    let o = bin()
        .args(["--quiet", "compare", "merge"])
        .arg(&cmp)
        .arg("--out")
        .arg(&merged)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(walk(&parent), before);
    std::fs::remove_file(parent.join(".m.lock")).unwrap();
    symlink(v.folder(), parent.join(".m.new-999999")).unwrap();
    let before = outside(&parent, &[&merged]);
    let o = bin()
        .args(["--quiet", "compare", "merge"])
        .arg(&cmp)
        .arg("--out")
        .arg(&merged)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut after = outside(&parent, &[&merged]);
    assert!(!after.contains_key(&parent.join(".m.new-999999")));
    after.insert(
        parent.join(".m.new-999999"),
        before[&parent.join(".m.new-999999")].clone(),
    );
    after.remove(&merged);
    assert_eq!(after, before, "merge wrote outside its folder");
    assert!(merged.join("compare.csv").exists());
    v.untouched("merge");
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn a_live_address_in_use_leaves_nothing_behind() {
    let base = scratch("offbpg-outside", "live");
    std::fs::create_dir_all(&base).unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let run = base.join("r");
    for attempt in 0..2 {
        let o = bin()
            .args(train_args(&run, &["--live", &addr]))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(&addr),
            "attempt {attempt}: {}",
            stderr(&o)
        );
        assert!(!stderr(&o).contains("already exists"), "{}", stderr(&o));
        assert!(!run.exists(), "attempt {attempt} left {}", run.display());
        assert_eq!(walk(&base), BTreeMap::new());
    }
    // into an empty folder given: it stays, empty
    std::fs::create_dir_all(&run).unwrap();
    let o = bin()
        .args(train_args(&run, &["--live", &addr]))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(walk(&run), BTreeMap::new());
    drop(taken);
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn an_edited_include_of_the_model_is_refused_on_resume() {
    let base = scratch("offbpg-outside", "include");
    std::fs::create_dir_all(&base).unwrap();
    let xml = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/pendulum.xml"))
        .unwrap();
    // the actuators move to an included file
    let start = xml.find("<actuator>").unwrap();
    let end = xml.find("</actuator>").unwrap() + "</actuator>".len();
    let main = format!(
        "{}<include file=\"parts/actuators.xml\"/>{}",
        &xml[..start],
        &xml[end..]
    );
    std::fs::create_dir_all(base.join("parts")).unwrap();
    let part = base.join("parts/actuators.xml");
    let actuators = format!("<mujoco>{}</mujoco>", &xml[start..end]);
    std::fs::write(base.join("mine.xml"), &main).unwrap();
    std::fs::write(&part, &actuators).unwrap();
    let run = base.join("r");
    let model = base.join("mine.xml");
    let o = bin()
        .args(train_args(
            &run,
            &["--model", model.to_str().unwrap(), "--keep-going"],
        ))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let mut config = json(&run.join("config.json"));
    let mut ckpt = json(&run.join("checkpoint.json"));
    config["run"]["budget"] = 15.into();
    ckpt["config"]["run"]["budget"] = 15.into();
    ckpt["state"]["finished"] = false.into();
    std::fs::write(run.join("config.json"), config.to_string()).unwrap();
    std::fs::write(run.join("checkpoint.json"), ckpt.to_string()).unwrap();
    // its log names the old budget: without it the run resumes with a new log
    std::fs::remove_file(run.join("episodes.mcap")).unwrap();
    std::fs::write(&part, actuators.replace("gear=\"100\"", "gear=\"150\"")).unwrap();
    let resume = || {
        bin()
            .args(["--quiet", "train", "--resume", run.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let o = resume();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("changed"), "{}", stderr(&o));
    std::fs::write(&part, &actuators).unwrap();
    let o = resume();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json(&run.join("summary.json"))["rollouts"], 15);
    std::fs::remove_dir_all(&base).unwrap();
}
