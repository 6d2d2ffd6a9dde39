//! MJCF written for current MuJoCo (3.x) on MuJoCo 2.2: the attributes 2.2 lacks, named with
//! their 2.2 equivalent, and the opt-in rewrite (`--compat`) that makes exactly these faithful
//! changes in memory.
//!
//! | written for 3.x | MuJoCo 2.2 equivalent (what `--compat` writes) |
//! |---|---|
//! | `<option integrator="implicitfast">` | `integrator="implicit"` (implicit in the same damping and actuator terms, plus the Coriolis derivative) |
//! | `<position kp="KP" kv="KV">` | `<general gainprm="KP" biastype="affine" biasprm="0 -KP -KV">`, the same force `KP (ctrl − q) − KV q̇` |
//!
//! Nothing else is changed. Without `--compat` a model that uses either is refused before
//! MuJoCo reads it, with an error naming the attribute, its line and the equivalent. A file
//! rewritten in memory is compiled from memory, so its mesh and texture folders are made
//! absolute (the file's own folder), and a file that `<include>`s others cannot be rewritten.

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use crate::error::{Result, SimError};
use crate::mj::Model;

/// One rewrite `--compat` made, in words (printed by the run and listed in its log).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Rewrite {
    /// Line of the element in the file (1-based).
    pub line: u32,
    /// What was written, and what it became.
    pub what: String,
}

impl std::fmt::Display for Rewrite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}: {}", self.line, self.what)
    }
}

/// One use of an attribute MuJoCo 2.2 lacks.
#[derive(Debug, Clone, PartialEq)]
struct Finding {
    line: u32,
    /// The error's text: the attribute and its 2.2 equivalent.
    problem: String,
    /// The text edits that rewrite it (empty if it cannot be rewritten faithfully).
    edits: Vec<(Range<usize>, String)>,
    /// Why it cannot be rewritten, if it cannot.
    refused: Option<String>,
    /// The rewrite in words.
    rewrite: String,
}

/// Loads the MJCF at `path`. A file using attributes MuJoCo 2.2 lacks is refused with an error
/// naming them and their 2.2 equivalent, unless `compat`, in which case they are rewritten in
/// memory and each rewrite is returned (an empty list: the file was loaded as it is).
pub fn load(path: &Path, compat: bool) -> Result<(Arc<Model>, Vec<Rewrite>)> {
    let text = match std::fs::read(path) {
        Ok(bytes) => String::from_utf8_lossy(&bytes).into_owned(),
        Err(source) => {
            return Err(SimError::ModelFile {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    let origin = path.display().to_string();
    let findings = scan(&text);
    if findings.is_empty() {
        return Ok((Model::from_xml_path(path)?, Vec::new()));
    }
    if !compat {
        // Each equivalent once: at its first use, later uses by line and attribute only.
        let mut said: Vec<&str> = Vec::new();
        let list: Vec<String> = findings
            .iter()
            .map(|f| {
                let (what, equivalent) = f.problem.split_once(" (").unwrap_or((&f.problem, ""));
                if said.contains(&equivalent) {
                    format!("line {}: {what}", f.line)
                } else {
                    said.push(equivalent);
                    format!("line {}: {}", f.line, f.problem)
                }
            })
            .collect();
        return Err(SimError::Xml {
            origin,
            message: format!(
                "it uses what MuJoCo 2.2 lacks: {}. Edit the file, or give --compat to make exactly these rewrites in memory",
                list.join("; ")
            ),
        });
    }
    if let Some(f) = findings.iter().find(|f| f.refused.is_some()) {
        return Err(SimError::Xml {
            origin,
            message: format!(
                "--compat cannot rewrite line {} ({}): {}",
                f.line,
                f.problem,
                f.refused.as_deref().unwrap_or_default()
            ),
        });
    }
    if text.contains("<include") {
        return Err(SimError::Xml {
            origin,
            message:
                "--compat cannot rewrite a model that <include>s other files (rewrite them by hand)"
                    .into(),
        });
    }
    let dir = path
        .canonicalize()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_default();
    let mut edits: Vec<(Range<usize>, String)> =
        findings.iter().flat_map(|f| f.edits.clone()).collect();
    edits.extend(absolute_asset_dirs(&text, &dir));
    let rewritten = apply(&text, edits);
    let model = Model::from_xml_str(&rewritten, &format!("{origin} (rewritten by --compat)"))?;
    Ok((
        model,
        findings
            .into_iter()
            .map(|f| Rewrite {
                line: f.line,
                what: f.rewrite,
            })
            .collect(),
    ))
}

/// Applies non-overlapping `edits` (byte ranges of `text` and their replacements).
fn apply(text: &str, mut edits: Vec<(Range<usize>, String)>) -> String {
    edits.sort_by_key(|(r, _)| std::cmp::Reverse(r.start));
    let mut out = text.to_string();
    for (r, s) in edits {
        out.replace_range(r, &s);
    }
    out
}

/// Every use of an attribute MuJoCo 2.2 lacks (an empty list for a document that does not
/// parse as XML: MuJoCo's own parser then says what is wrong).
fn scan(text: &str) -> Vec<Finding> {
    let doc = match roxmltree::Document::parse(text) {
        Ok(doc) => doc,
        Err(e) => return scan_text(text, &e.to_string()),
    };
    let defaults_kp = default_kp(&doc);
    let mut out = Vec::new();
    for node in doc.descendants().filter(|n| n.is_element()) {
        let line = doc.text_pos_at(node.range().start).row;
        let tag = node.tag_name().name();
        if tag == "option" {
            if let Some(a) = node
                .attributes()
                .find(|a| a.name() == "integrator" && a.value() == "implicitfast")
            {
                out.push(Finding {
                    line,
                    problem: "<option integrator=\"implicitfast\"> (MuJoCo 2.2 has no implicitfast; its equivalent is integrator=\"implicit\")".into(),
                    edits: vec![(a.range_value(), "implicit".into())],
                    refused: None,
                    rewrite: "<option integrator=\"implicitfast\"> → integrator=\"implicit\"".into(),
                });
            }
        }
        if tag == "position" {
            let Some(kv) = node.attributes().find(|a| a.name() == "kv") else {
                continue;
            };
            let in_default = node
                .ancestors()
                .any(|a| a.is_element() && a.tag_name().name() == "default");
            let problem = format!(
                "<position kv=\"{}\"> (MuJoCo 2.2's position actuator has no kv; its equivalent is <general gainprm=\"KP\" biastype=\"affine\" biasprm=\"0 -KP -KV\">, or damping on the joint)",
                kv.value()
            );
            if in_default {
                out.push(Finding {
                    line,
                    problem,
                    edits: Vec::new(),
                    refused: Some(
                        "kv in a <default> class (write kv on each <position> of the actuator section instead)"
                            .into(),
                    ),
                    rewrite: String::new(),
                });
                continue;
            }
            let kp = match node.attribute("kp") {
                Some(k) => Some(k.to_string()),
                None => {
                    let class = node.attribute("class").unwrap_or("main");
                    defaults_kp
                        .iter()
                        .find(|(c, _)| c == class)
                        .and_then(|(_, k)| k.clone())
                }
            };
            let kp = kp.unwrap_or_else(|| "1".to_string());
            let parse = |s: &str| s.trim().parse::<f64>().ok();
            let (Some(kpv), Some(kvv)) = (parse(&kp), parse(kv.value())) else {
                out.push(Finding {
                    line,
                    problem,
                    edits: Vec::new(),
                    refused: Some(format!(
                        "kp \"{kp}\" or kv \"{}\" is not one number",
                        kv.value()
                    )),
                    rewrite: String::new(),
                });
                continue;
            };
            let mut edits = Vec::new();
            let start = node.range().start + 1;
            edits.push((start..start + "position".len(), "general".to_string()));
            if let Some(a) = node.attributes().find(|a| a.name() == "kp") {
                edits.push((a.range(), String::new()));
            }
            edits.push((
                kv.range(),
                format!(
                    "gainprm=\"{kpv}\" biastype=\"affine\" biasprm=\"0 {} {}\"",
                    -kpv, -kvv
                ),
            ));
            let src = &text[node.range()];
            if !src.ends_with("/>") {
                let end = node.range().end;
                let close = "</position>".len();
                if text[..end].ends_with("</position>") {
                    edits.push((end - close + 2..end - 1, "general".into()));
                }
            }
            let name = node
                .attribute("name")
                .map(|n| format!(" '{n}'"))
                .unwrap_or_default();
            out.push(Finding {
                line,
                problem,
                edits,
                refused: None,
                rewrite: format!(
                    "<position{name} kp=\"{kp}\" kv=\"{}\"> → <general gainprm=\"{kpv}\" biastype=\"affine\" biasprm=\"0 {} {}\">",
                    kv.value(),
                    -kpv,
                    -kvv
                ),
            });
        }
    }
    out
}

/// The findings of a document the strict XML parser refuses (MuJoCo's parser is lenient, for
/// example about `--` in comments): each line that names `implicitfast` or a `kv` attribute,
/// with the error's text and no rewrite.
fn scan_text(text: &str, why: &str) -> Vec<Finding> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let code = line.split("<!--").next().unwrap_or("");
        let problem = if code.contains("\"implicitfast\"") {
            "integrator=\"implicitfast\" (MuJoCo 2.2 has no implicitfast; its equivalent is integrator=\"implicit\")"
        } else if code.contains("<position") && code.contains(" kv=") {
            "<position kv=...> (MuJoCo 2.2's position actuator has no kv; its equivalent is <general gainprm=\"KP\" biastype=\"affine\" biasprm=\"0 -KP -KV\">, or damping on the joint)"
        } else {
            continue;
        };
        out.push(Finding {
            line: k as u32 + 1,
            problem: problem.into(),
            edits: Vec::new(),
            refused: Some(format!("the file is not strict XML ({why})")),
            rewrite: String::new(),
        });
    }
    out
}

/// The `kp` each default class gives its `<position>` actuators (a class without one inherits
/// its parent's), by class name (`main` for the top-level default).
fn default_kp(doc: &roxmltree::Document) -> Vec<(String, Option<String>)> {
    let mut out = Vec::new();
    for d in doc
        .descendants()
        .filter(|n| n.is_element() && n.tag_name().name() == "default")
    {
        let name = d.attribute("class").unwrap_or("main").to_string();
        let own = d
            .children()
            .find(|c| c.is_element() && c.tag_name().name() == "position")
            .and_then(|p| p.attribute("kp"))
            .map(str::to_string);
        let inherited = || {
            d.ancestors()
                .skip(1)
                .filter(|a| a.is_element() && a.tag_name().name() == "default")
                .find_map(|a| {
                    a.children()
                        .find(|c| c.is_element() && c.tag_name().name() == "position")
                        .and_then(|p| p.attribute("kp"))
                        .map(str::to_string)
                })
        };
        out.push((name, own.or_else(inherited)));
    }
    out
}

/// Edits that make `<compiler meshdir/texturedir>` absolute (under `dir`), adding them when
/// absent, so that a document compiled from memory finds its assets.
fn absolute_asset_dirs(text: &str, dir: &Path) -> Vec<(Range<usize>, String)> {
    let Ok(doc) = roxmltree::Document::parse(text) else {
        return Vec::new();
    };
    let abs = |v: &str| {
        let p = Path::new(v);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            dir.join(p)
        }
    };
    let quote = |p: std::path::PathBuf| {
        let mut s = p.display().to_string();
        if !s.ends_with('/') {
            s.push('/');
        }
        s.replace('"', "&quot;")
    };
    let compiler = doc
        .descendants()
        .find(|n| n.is_element() && n.tag_name().name() == "compiler");
    let mut edits = Vec::new();
    match compiler {
        Some(c) => {
            let mut add = String::new();
            for key in ["meshdir", "texturedir"] {
                match c.attributes().find(|a| a.name() == key) {
                    Some(a) => edits.push((a.range_value(), quote(abs(a.value())))),
                    None => add.push_str(&format!(" {key}=\"{}\"", quote(dir.to_path_buf()))),
                }
            }
            let at = c.range().start + "<compiler".len();
            edits.push((at..at, add));
        }
        None => {
            let root = doc.root_element();
            let at = text[root.range()]
                .find('>')
                .map(|k| root.range().start + k + 1)
                .unwrap_or(root.range().start);
            let d = quote(dir.to_path_buf());
            edits.push((
                at..at,
                format!("<compiler meshdir=\"{d}\" texturedir=\"{d}\"/>"),
            ));
        }
    }
    edits
}

#[cfg(test)]
mod tests {
    use super::*;

    const CURRENT: &str = r#"<mujoco><option timestep="0.002" integrator="implicitfast"/>
      <default><position kp="300"/><default class="w"><position kp="50"/></default></default>
      <worldbody><body><joint name="a" axis="0 1 0"/><geom size="0.1"/>
        <body pos="0 0 0.3"><joint name="b" axis="0 1 0"/><geom size="0.1"/></body></body></worldbody>
      <actuator><position name="pa" joint="a" kp="2000" kv="60"/>
        <position name="pb" joint="b" class="w" kv="5"></position></actuator></mujoco>"#;

    #[test]
    fn each_attribute_2_2_lacks_is_found_with_its_equivalent() {
        let f = scan(CURRENT);
        assert_eq!(f.len(), 3, "{f:?}");
        assert!(f[0].problem.contains("implicitfast") && f[0].problem.contains("\"implicit\""));
        assert!(
            f[1].problem.contains("kv=\"60\"") && f[1].problem.contains("biasprm=\"0 -KP -KV\"")
        );
        assert!(f[1].problem.contains("damping on the joint"));
        assert!(
            f[1].rewrite.contains("biasprm=\"0 -2000 -60\""),
            "{}",
            f[1].rewrite
        );
        // kp from the class.
        assert!(f[2].rewrite.contains("gainprm=\"50\""), "{}", f[2].rewrite);
        assert!(
            f[2].rewrite.contains("biasprm=\"0 -50 -5\""),
            "{}",
            f[2].rewrite
        );
    }

    #[test]
    fn the_rewrite_compiles_to_the_same_servo_on_mujoco_2_2() {
        let f = scan(CURRENT);
        let edits = f.iter().flat_map(|f| f.edits.clone()).collect();
        let out = apply(CURRENT, edits);
        assert!(
            !out.contains("kv") && !out.contains("implicitfast"),
            "{out}"
        );
        assert!(out.contains("</general>"), "{out}");
        let m = Model::from_xml_str(&out, "rewritten").unwrap();
        assert_eq!(m.integrator(), mujoco_sys::mjINT_IMPLICIT as i32);
        let (g, b) = m.actuator_prm(0);
        assert_eq!((g[0], b), (2000.0, [0.0, -2000.0, -60.0]));
        let (g, b) = m.actuator_prm(1);
        assert_eq!((g[0], b), (50.0, [0.0, -50.0, -5.0]));
        assert_eq!(m.actuator_types(0).2, mujoco_sys::mjBIAS_AFFINE);
        // MuJoCo 2.2 itself refuses the original.
        assert!(Model::from_xml_str(CURRENT, "original").is_err());
    }

    #[test]
    fn kv_in_a_default_class_is_refused_and_clean_files_have_no_findings() {
        let xml = CURRENT.replace(r#"<position kp="50"/>"#, r#"<position kp="50" kv="3"/>"#);
        let f = scan(&xml);
        assert!(f.iter().any(|f| f
            .refused
            .as_deref()
            .is_some_and(|r| r.contains("<default>"))));
        assert!(scan(crate::tasks::ARM7_XML).is_empty());
    }

    #[test]
    fn asset_folders_are_made_absolute() {
        let xml = r#"<mujoco><compiler angle="radian" meshdir="meshes"/></mujoco>"#;
        let out = apply(xml, absolute_asset_dirs(xml, Path::new("/m/arm")));
        assert!(out.contains(r#"meshdir="/m/arm/meshes/""#), "{out}");
        assert!(out.contains(r#"texturedir="/m/arm/""#), "{out}");
        let xml = "<mujoco model=\"x\"><worldbody/></mujoco>";
        let out = apply(xml, absolute_asset_dirs(xml, Path::new("/m")));
        assert!(
            out.starts_with("<mujoco model=\"x\"><compiler meshdir=\"/m/\""),
            "{out}"
        );
    }
}
