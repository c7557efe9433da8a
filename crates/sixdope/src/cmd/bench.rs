//! `sixdope bench SUITE.toml`: tracks every sequence of a suite and writes a paper-style table
//! (ADD-S, ADD, Chamfer distance, time per frame; per sequence and averaged) as markdown and JSON.
//!
//! A suite file lists sequences; paths are relative to the suite file and `$VAR` / `${VAR}` are
//! expanded from the environment (e.g. `$SIXDOPE_DATA`). A sequence is either a folder on disk
//! (any layout `sixdope track` reads) or a synthetic one generated in-process:
//!
//! ```toml
//! name = "shared data"
//! [[sequence]]
//! name = "mustard0"
//! path = "$SIXDOPE_DATA/mustard0"
//! masks = "masks"                     # optional, relative to the sequence folder
//! poses = "poses_foundationpose"      # optional ground-truth folder
//! model = "$SIXDOPE_DATA/models/006_mustard_bottle/points.xyz"
//! gt_mesh = "$SIXDOPE_DATA/models/006_mustard_bottle/geometry.obj"   # optional, for Chamfer
//!
//! [[sequence]]
//! name = "synthetic box"
//! synth = { model = "builtin:box", frames = 300, seed = 1, speed_deg = 3.0, occluders = 1, noise = "realsense" }
//! ```

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sixdope_geom::TriMesh;
use sixdope_io::{OpenOptions, Sequence};
use sixdope_track::TrackerConfig;

use super::track::{RunOptions, load_model_points, track_sequence};

/// Arguments of `sixdope bench`.
#[derive(clap::Args)]
pub struct Args {
    /// The suite file (TOML): a list of sequences with their models.
    pub suite: PathBuf,
    /// Folder for per-sequence outputs and the tables (`bench.md`, `bench.json`).
    #[arg(long, default_value = "bench-out")]
    pub out: PathBuf,
    /// Run only the sequences whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Process at most this many frames of each sequence (quick checks).
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Suite {
    #[serde(default)]
    name: Option<String>,
    #[serde(rename = "sequence", default)]
    sequences: Vec<SuiteEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteEntry {
    name: String,
    path: Option<String>,
    format: Option<String>,
    object: Option<String>,
    masks: Option<String>,
    poses: Option<String>,
    model: Option<String>,
    gt_mesh: Option<String>,
    synth: Option<SynthEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SynthEntry {
    model: String,
    #[serde(default)]
    frames: Option<usize>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    speed_deg: Option<f64>,
    #[serde(default)]
    occluders: Option<usize>,
    #[serde(default)]
    noise: Option<String>,
    #[serde(default)]
    motion: Option<String>,
}

/// One row of the results table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Sequence name from the suite.
    pub sequence: String,
    /// Frames tracked.
    pub frames: usize,
    /// ADD-S AUC over [0, 0.1] m, percent.
    pub adds_auc: Option<f64>,
    /// ADD AUC over [0, 0.1] m, percent.
    pub add_auc: Option<f64>,
    /// Chamfer distance of the reconstructed mesh to the GT mesh, cm (when both exist).
    pub chamfer_cm: Option<f64>,
    /// Mean tracking time per frame, milliseconds (decoding excluded).
    pub mean_ms: f64,
    /// Frames marked lost.
    pub lost: usize,
    /// Error that stopped this sequence, if any (the suite goes on).
    pub error: Option<String>,
}

/// Expands `$VAR` and `${VAR}`; an unset variable is an error naming it.
fn expand(s: &str) -> anyhow::Result<String> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find('$') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        let (name, tail) = if let Some(b) = after.strip_prefix('{') {
            let end = b
                .find('}')
                .with_context(|| format!("unclosed ${{ in `{s}`"))?;
            (&b[..end], &b[end + 1..])
        } else {
            let end = after
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(after.len());
            (&after[..end], &after[end..])
        };
        let val = std::env::var(name).with_context(|| {
            format!("`{s}` needs the environment variable {name}, which is not set")
        })?;
        out.push_str(&val);
        rest = tail;
    }
    out.push_str(rest);
    Ok(out)
}

fn resolve(base: &Path, s: &str) -> anyhow::Result<PathBuf> {
    let p = PathBuf::from(expand(s)?);
    Ok(if p.is_absolute() { p } else { base.join(p) })
}

fn synth_config(e: &SynthEntry, base: &Path) -> anyhow::Result<sixdope_synth::SynthConfig> {
    let model = if e.model.starts_with("builtin:") {
        e.model.parse().map_err(anyhow::Error::msg)?
    } else {
        sixdope_synth::ModelSpec::Path(resolve(base, &e.model)?)
    };
    let mut c = sixdope_synth::SynthConfig {
        model,
        ..Default::default()
    };
    if let Some(v) = e.frames {
        c.frames = v;
    }
    if let Some(v) = e.seed {
        c.seed = v;
    }
    if let Some(v) = e.speed_deg {
        c.speed_deg = v;
    }
    if let Some(v) = e.occluders {
        c.occluders = v;
    }
    if let Some(v) = &e.noise {
        c.noise = v.parse().map_err(anyhow::Error::msg)?;
    }
    if let Some(v) = &e.motion {
        c.motion = v.parse().map_err(anyhow::Error::msg)?;
    }
    c.validate()?;
    Ok(c)
}

fn run_entry(e: &SuiteEntry, base: &Path, out_root: &Path, args: &Args) -> anyhow::Result<Row> {
    let (seq, points, gt_mesh): (Box<dyn Sequence>, Vec<sixdope_geom::Vec3>, Option<TriMesh>) =
        match (&e.path, &e.synth) {
            (Some(_), Some(_)) => anyhow::bail!("`{}` has both `path` and `synth`", e.name),
            (None, None) => anyhow::bail!("`{}` needs `path` or `synth`", e.name),
            (None, Some(s)) => {
                let cfg = synth_config(s, base)?;
                let seq = sixdope_synth::SynthSequence::new(&cfg)?;
                let points = seq.synthesizer().model_points();
                let mesh = seq.synthesizer().model_mesh();
                (Box::new(seq), points, Some(mesh))
            }
            (Some(p), None) => {
                let dir = resolve(base, p)?;
                let opts = OpenOptions {
                    format: e
                        .format
                        .as_deref()
                        .map(str::parse)
                        .transpose()
                        .map_err(anyhow::Error::msg)?,
                    object: e.object.clone(),
                    masks_dir: e.masks.as_deref().map(PathBuf::from),
                    poses_dir: e.poses.as_deref().map(PathBuf::from),
                };
                let seq = sixdope_io::open_sequence(&dir, &opts)?;
                let model = e.model.as_deref().with_context(|| {
                    format!("`{}` needs `model` (points.xyz or a mesh)", e.name)
                })?;
                let points = load_model_points(&resolve(base, model)?)?;
                let mesh = match &e.gt_mesh {
                    Some(m) => Some(sixdope_io::mesh::read_mesh(&resolve(base, m)?)?),
                    None => None,
                };
                (seq, points, mesh)
            }
        };
    let n = seq.len();
    let n = args.max_frames.map_or(n, |m| m.min(n));
    let out = out_root.join(sanitize(&e.name));
    let opts = RunOptions {
        indices: (0..n).collect(),
        config: TrackerConfig::default(),
        first_mask_only: false,
        progress: !args.quiet,
        field: None,
        rerun: None,
        realtime: None,
    };
    let run = track_sequence(seq, &opts, &out)?;
    let (mut add, mut adds) = (None, None);
    let mut chamfer = None;
    if !run.gt.is_empty() {
        let ev = sixdope_eval::PoseEvaluation::new(points)?;
        let rep = ev.evaluate(&run.gt, &run.poses)?;
        add = Some(rep.add_auc);
        adds = Some(rep.adds_auc);
        let pred_mesh = out.join("mesh.ply");
        if let (Some(gt_mesh), true) = (&gt_mesh, pred_mesh.is_file())
            && let Some((_, gt0, pred0)) = sixdope_eval::reference_frame(&run.gt, &run.poses)
        {
            let pm = sixdope_io::mesh::read_mesh(&pred_mesh)?;
            chamfer = Some(sixdope_eval::chamfer_cm(
                gt_mesh, &pm, &gt0, &pred0, false, 100_000, 0,
            )?);
        }
    }
    Ok(Row {
        sequence: e.name.clone(),
        frames: run.summary.frames,
        adds_auc: adds,
        add_auc: add,
        chamfer_cm: chamfer,
        mean_ms: run.summary.mean_ms,
        lost: run.summary.lost_frames.len(),
        error: None,
    })
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_string(), |x| format!("{x:.digits$}"))
}

fn mean_of(rows: &[Row], f: impl Fn(&Row) -> Option<f64>) -> Option<f64> {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| r.error.is_none())
        .filter_map(&f)
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The markdown table of a run (one row per sequence plus the mean of the rows that ran).
pub fn markdown(title: &str, rows: &[Row]) -> String {
    let mut s = format!(
        "## {title}\n\n| sequence | frames | ADD-S AUC | ADD AUC | CD (cm) | ms/frame | lost |\n|---|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        if let Some(e) = &r.error {
            s.push_str(&format!(
                "| {} | failed: {} | | | | | |\n",
                r.sequence,
                e.replace('|', "/")
            ));
            continue;
        }
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {:.1} | {} |\n",
            r.sequence,
            r.frames,
            fmt_opt(r.adds_auc, 2),
            fmt_opt(r.add_auc, 2),
            fmt_opt(r.chamfer_cm, 3),
            r.mean_ms,
            r.lost
        ));
    }
    s.push_str(&format!(
        "| **mean** | | {} | {} | {} | {} | |\n",
        fmt_opt(mean_of(rows, |r| r.adds_auc), 2),
        fmt_opt(mean_of(rows, |r| r.add_auc), 2),
        fmt_opt(mean_of(rows, |r| r.chamfer_cm), 3),
        fmt_opt(mean_of(rows, |r| Some(r.mean_ms)), 1),
    ));
    s
}

/// Runs `sixdope bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.suite)
        .with_context(|| format!("cannot read suite {}", args.suite.display()))?;
    let suite: Suite = toml::from_str(&text)
        .with_context(|| format!("cannot parse suite {}", args.suite.display()))?;
    let base = args
        .suite
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let entries: Vec<&SuiteEntry> = suite
        .sequences
        .iter()
        .filter(|e| args.only.as_deref().is_none_or(|o| e.name.contains(o)))
        .collect();
    if entries.is_empty() {
        anyhow::bail!("{}: no sequences to run", args.suite.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let title = suite
        .name
        .clone()
        .unwrap_or_else(|| args.suite.display().to_string());
    let mut rows = Vec::new();
    for (k, e) in entries.iter().enumerate() {
        if !args.quiet {
            eprintln!("[{}/{}] {}", k + 1, entries.len(), e.name);
        }
        let row = run_entry(e, &base, &args.out, &args).unwrap_or_else(|err| {
            eprintln!("warning: {}: {err:#}", e.name);
            Row {
                sequence: e.name.clone(),
                frames: 0,
                adds_auc: None,
                add_auc: None,
                chamfer_cm: None,
                mean_ms: 0.0,
                lost: 0,
                error: Some(format!("{err:#}")),
            }
        });
        rows.push(row);
        // Written after every sequence, so an interrupted suite keeps its finished rows.
        let md = markdown(&title, &rows);
        std::fs::write(args.out.join("bench.md"), &md)
            .with_context(|| format!("cannot write {}", args.out.join("bench.md").display()))?;
        let json = serde_json::json!({ "suite": title, "rows": rows });
        std::fs::write(
            args.out.join("bench.json"),
            serde_json::to_string_pretty(&json)? + "\n",
        )
        .with_context(|| format!("cannot write {}", args.out.join("bench.json").display()))?;
    }
    println!("{}", markdown(&title, &rows));
    println!(
        "tables in {} and {}",
        args.out.join("bench.md").display(),
        args.out.join("bench.json").display()
    );
    if rows.iter().all(|r| r.error.is_some()) {
        anyhow::bail!("every sequence of the suite failed");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expands_variables_and_reports_unset_ones() {
        // A name nobody sets: expanding it must fail and name it.
        let key = "SIXDOPE_BENCH_TEST_VAR";
        assert!(expand(&format!("${key}/x")).is_err());
        assert_eq!(expand("plain/path").expect("no vars"), "plain/path");
        let path = std::env::var("PATH").expect("PATH is set");
        assert_eq!(expand("${PATH}/a").expect("set"), format!("{path}/a"));
        assert_eq!(expand("$PATH-b").expect("set"), format!("{path}-b"));
        let e = expand(&format!("${key}/x")).expect_err("unset").to_string();
        assert!(e.contains(key), "{e}");
    }

    #[test]
    fn markdown_has_a_mean_row_over_successful_rows() {
        let ok = |name: &str, adds: f64| Row {
            sequence: name.into(),
            frames: 10,
            adds_auc: Some(adds),
            add_auc: Some(adds - 5.0),
            chamfer_cm: None,
            mean_ms: 20.0,
            lost: 0,
            error: None,
        };
        let mut failed = ok("c", 0.0);
        failed.error = Some("boom".into());
        let md = markdown("t", &[ok("a", 90.0), ok("b", 100.0), failed]);
        assert!(
            md.contains("| **mean** | | 95.00 | 90.00 | – | 20.0 | |"),
            "{md}"
        );
        assert!(md.contains("failed: boom"));
    }

    #[test]
    fn suite_files_parse_and_reject_unknown_keys() {
        let s: Suite = toml::from_str(
            "name = \"x\"\n[[sequence]]\nname = \"a\"\nsynth = { model = \"builtin:box\", frames = 5 }\n",
        )
        .expect("parses");
        assert_eq!(s.sequences.len(), 1);
        assert!(toml::from_str::<Suite>("[[sequence]]\nname = \"a\"\nbogus = 1\n").is_err());
    }
}
