//! `stylenet batch`: `stylize` over many pairs for 3D data augmentation (DESIGN 4). One output
//! per pair, written atomically and skipped when already there, so a batch is resumable and
//! runs unchanged as shard I of N (a Kubernetes Indexed Job, a Slurm job array): pair k belongs
//! to shard k mod N. The device and the style network are made once per process.

use crate::cli::stylize::{check_options, run_with_progress, style_for, Engine};
use crate::{ms, write_atomic, Failure};
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use stylenet::io;
use stylenet::pipeline::Options;

/// One pair to stylize and where its result goes.
#[derive(Clone, Debug, PartialEq)]
pub struct Pair {
    pub source: PathBuf,
    pub target: PathBuf,
    pub output: PathBuf,
}

/// `I/N` with I < N.
pub fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard {text}: expected I/N with 0 <= I < N (e.g. 0/4)");
    let (i, n) = text.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("model")
        .to_string()
}

/// The default output name of a pair: `<source stem>__<target stem>.glb`.
fn output_name(source: &Path, target: &Path) -> String {
    format!("{}__{}.glb", stem(source), stem(target))
}

/// Pairs from a CSV file: `source,target[,output]` per row, paths relative to the CSV's folder
/// (outputs relative to `out`); a first row `source,target...` is a header; rows starting with
/// `#` are comments.
pub fn read_pairs(csv_path: &Path, out: &Path) -> Result<Vec<Pair>, Failure> {
    let shown = csv_path.display().to_string();
    let text = std::fs::read_to_string(csv_path)
        .map_err(|e| Failure::from(io::LoadError::new(&shown, format!("cannot read ({e})"))))?;
    let base = csv_path.parent().unwrap_or(Path::new("."));
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut pairs = Vec::new();
    for (row, record) in reader.records().enumerate() {
        let record =
            record.map_err(|e| Failure::from(io::LoadError::new(&shown, format!("not CSV: {e}"))))?;
        let fields: Vec<&str> = record.iter().collect();
        if row == 0 && fields.first().is_some_and(|f| f.eq_ignore_ascii_case("source")) {
            continue;
        }
        if fields.iter().all(|f| f.is_empty()) {
            continue;
        }
        let line = record.position().map_or(row as u64 + 1, |p| p.line());
        match fields.as_slice() {
            [s, t] | [s, t, ""] => pairs.push(Pair {
                source: base.join(s),
                target: base.join(t),
                output: out.join(output_name(Path::new(s), Path::new(t))),
            }),
            [s, t, o] => pairs.push(Pair {
                source: base.join(s),
                target: base.join(t),
                output: out.join(o),
            }),
            _ => {
                return Err(Failure::from(io::LoadError::new(
                    &shown,
                    format!(
                        "line {line}: expected source,target[,output], found {} fields",
                        fields.len()
                    ),
                )))
            }
        }
    }
    if pairs.is_empty() {
        return Err(Failure::from(io::LoadError::new(&shown, "no pairs in the file")));
    }
    Ok(pairs)
}

/// Every ordered pair (i != j) of the models in `dir`: its .glb and .gltf files, and those one
/// folder down (a multi-file model in a folder of its own), sorted by path.
pub fn all_pairs(dir: &Path, out: &Path) -> Result<Vec<Pair>, Failure> {
    let shown = dir.display().to_string();
    let list = |d: &Path| -> Result<Vec<PathBuf>, Failure> {
        let entries = std::fs::read_dir(d).map_err(|e| {
            Failure::from(io::LoadError::new(
                d.display().to_string(),
                format!("cannot list ({e})"),
            ))
        })?;
        Ok(entries.flatten().map(|e| e.path()).collect())
    };
    let is_model = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("gltf"))
    };
    let mut models = Vec::new();
    for p in list(dir)? {
        if p.is_dir() {
            models.extend(list(&p)?.into_iter().filter(|q| q.is_file() && is_model(q)));
        } else if is_model(&p) {
            models.push(p);
        }
    }
    models.sort();
    if models.len() < 2 {
        return Err(Failure::from(io::LoadError::new(
            &shown,
            format!("{} model(s) found; a batch needs at least 2", models.len()),
        )));
    }
    let mut pairs = Vec::new();
    for s in &models {
        for t in &models {
            if s != t {
                pairs.push(Pair {
                    source: s.clone(),
                    target: t.clone(),
                    output: out.join(output_name(s, t)),
                });
            }
        }
    }
    Ok(pairs)
}

/// Two pairs writing the same file would race: refused up front.
fn check_unique_outputs(pairs: &[Pair]) -> Result<(), Failure> {
    let mut seen = std::collections::HashMap::new();
    for (k, p) in pairs.iter().enumerate() {
        if let Some(first) = seen.insert(p.output.clone(), k) {
            return Err(Failure::usage(format!(
                "pairs {} and {} both write {} (give the third CSV column an output name)",
                first + 1,
                k + 1,
                p.output.display()
            )));
        }
    }
    Ok(())
}

/// One pair: load, stylize, write. Bad input is this pair's failure (the batch goes on); a
/// GPU failure ends the batch (the device may be gone).
fn stylize_pair(
    engine: &Engine,
    pair: &Pair,
    texture_target: Option<&Path>,
    options: &Options,
) -> Result<Value, Failure> {
    let t = Instant::now();
    let (source_name, target_name) = (
        pair.source.display().to_string(),
        pair.target.display().to_string(),
    );
    let src = io::load_path(&pair.source)?;
    let tgt = io::load_path(&pair.target)?;
    let style = if options.texture {
        style_for(&src.mesh, &source_name, &tgt.mesh, &target_name, texture_target)?
    } else {
        Err(String::new())
    };
    let names = [source_name.as_str(), target_name.as_str()];
    let outcome = run_with_progress(engine, &src.mesh, &tgt.mesh, names, style, options)?;
    let (glb, export_warnings) = io::export_model(&src, &outcome.mesh, outcome.field.as_ref())
        .map_err(|e| Failure::file(pair.output.display().to_string(), e))?;
    write_atomic(&pair.output, &glb)?;
    let mut line = crate::cli::stylize::outcome_json(&outcome, options);
    line["source"] = json!(pair.source);
    line["target"] = json!(pair.target);
    line["output"] = json!(pair.output);
    line["warnings_from_inputs"] = json!([src.warnings, tgt.warnings].concat());
    line["export_warnings"] = json!(export_warnings);
    line["bytes"] = json!(glb.len());
    line["ms"] = json!(ms(t));
    Ok(line)
}

pub struct BatchArgs<'a> {
    pub pairs: Option<&'a Path>,
    pub models: Option<&'a Path>,
    pub out: &'a Path,
    pub shard: &'a str,
    pub texture_target: Option<&'a Path>,
    pub options: Options,
}

pub fn batch(args: &BatchArgs, report: &mut Value) -> Result<(), Failure> {
    let t = Instant::now();
    check_options(&args.options)?;
    let (shard, shards) = parse_shard(args.shard).map_err(Failure::usage)?;
    let pairs = match (args.pairs, args.models) {
        (Some(csv), None) => read_pairs(csv, args.out)?,
        (None, Some(dir)) => all_pairs(dir, args.out)?,
        _ => {
            return Err(Failure::usage(
                "give exactly one of --pairs PAIRS.csv and --models DIR",
            ))
        }
    };
    std::fs::create_dir_all(args.out).map_err(|e| {
        Failure::file(
            args.out.display().to_string(),
            format!("cannot create the output folder ({e})"),
        )
    })?;
    check_unique_outputs(&pairs)?;
    let mine: Vec<(usize, &Pair)> = pairs
        .iter()
        .enumerate()
        .filter(|(k, _)| k % shards == shard)
        .collect();
    let todo: Vec<&(usize, &Pair)> = mine.iter().filter(|(_, p)| !p.output.exists()).collect();
    eprintln!(
        "batch: {} pairs, shard {shard}/{shards} has {}: {} done already, {} to do",
        pairs.len(),
        mine.len(),
        mine.len() - todo.len(),
        todo.len()
    );
    let manifest_path = args.out.join(format!("manifest-{shard}-of-{shards}.jsonl"));
    let mut failed = Vec::new();
    let mut done = 0;
    if !todo.is_empty() {
        let o = &args.options;
        let engine = Engine::new(o.texture, o.texture && o.finetune && o.finetune_steps > 0)?;
        let mut manifest = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&manifest_path)
            .map_err(|e| Failure::file(manifest_path.display().to_string(), format!("cannot open ({e})")))?;
        for (n, (k, pair)) in todo.iter().enumerate() {
            eprintln!(
                "[{}/{}] pair {}: {} -> {}",
                n + 1,
                todo.len(),
                k + 1,
                pair.source.display(),
                pair.target.display()
            );
            match stylize_pair(&engine, pair, args.texture_target, &args.options) {
                Ok(line) => {
                    done += 1;
                    writeln!(manifest, "{line}")
                        .and_then(|_| manifest.flush())
                        .map_err(|e| {
                            Failure::file(manifest_path.display().to_string(), format!("cannot write ({e})"))
                        })?;
                }
                // The device may be gone: stop, with what was done kept.
                Err(f) if matches!(f.error(), stylenet::Error::Gpu(_)) => return Err(f),
                Err(f) => {
                    let message = f.error().to_string();
                    eprintln!("error: {message}");
                    failed.push(json!({"pair": k + 1, "source": pair.source, "target": pair.target, "error": message}));
                }
            }
        }
    }
    *report = json!({
        "pairs": pairs.len(),
        "shard": format!("{shard}/{shards}"),
        "in_shard": mine.len(),
        "skipped": mine.len() - todo.len(),
        "done": done,
        "failed": failed,
        "manifest": manifest_path,
        "ms": ms(t),
    });
    eprintln!(
        "batch: shard {shard}/{shards}: {done} written, {} skipped (already there), {} failed",
        mine.len() - todo.len(),
        failed.len()
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(Failure::Reported(stylenet::Error::input(format!(
            "{} of {} pairs failed (see the errors above)",
            failed.len(),
            todo.len()
        ))))
    }
}
