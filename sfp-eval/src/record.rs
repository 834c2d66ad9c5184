//! One evaluation's result as a JSON record, JSON files of records, and the markdown table.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The keys of a record, exactly, in the order they are written.
pub const KEYS: [&str; 10] = [
    "task",
    "policy",
    "target",
    "episodes",
    "success_rate",
    "ci95",
    "mean_score",
    "evals_per_action",
    "host_us_per_action",
    "mcu_instructions_per_action",
];

/// Keys written after [`KEYS`]: measurements beyond the list (optional when read).
pub const EXTRA_KEYS: [&str; 4] = ["mcu_peak_instructions_per_step", "board", "precision", "per_episode"];

/// One episode of an evaluation, so that two runs (host and MCU, before and after a change) can
/// be compared episode by episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The seed the task was reset with.
    pub seed: u64,
    /// Whether it succeeded.
    pub success: bool,
    /// The task's episode score.
    pub score: f32,
    /// Control steps taken.
    pub steps: usize,
    /// Network evaluations (`None` for the expert).
    pub evals: Option<u64>,
    /// Instructions the device measured (MCU target only, where measured).
    pub mcu_instructions: Option<u64>,
}

/// The result of evaluating one policy on one task on one target. Written and read with serde:
/// the fields are the JSON keys, in [`KEYS`] then [`EXTRA_KEYS`] order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Task name (`reach`, `pusht`, `pushbox`).
    pub task: String,
    /// Policy label (`--label`, else the blob's file stem, or `expert`).
    pub policy: String,
    /// `host`, `mcu` (QEMU or a board) or `mcu-in-process` (the device loop on the host).
    pub target: String,
    /// Episodes run.
    pub episodes: usize,
    /// Successes / episodes.
    pub success_rate: f64,
    /// Wilson 95 % interval of the success rate.
    pub ci95: (f64, f64),
    /// Mean episode score.
    pub mean_score: f64,
    /// Network evaluations per action (mean over episodes of evaluations / actions); `None`
    /// for the expert.
    pub evals_per_action: Option<f64>,
    /// Mean wall time of the policy step, µs per action (host target only).
    pub host_us_per_action: Option<f64>,
    /// Mean instructions the device measured per action (MCU target only, where measured).
    pub mcu_instructions_per_action: Option<f64>,
    /// The most instructions one control step took after an episode's first (worst-case
    /// latency in motion; the chunked sampler's re-planning steps). Not one of the issue's
    /// [`KEYS`]: written after them, and absent in older files reads as `None`.
    #[serde(default)]
    pub mcu_peak_instructions_per_step: Option<f64>,
    /// The board that ran the policy (its name in the firmware's description, `in-process`
    /// for the device loop on the host, `serial` for a board whose ELF was not given); `None`
    /// on the host target. Part of the record's identity, so runs of one label on two boards
    /// are two records. Absent in older files: read as `None`.
    #[serde(default)]
    pub board: Option<String>,
    /// The blob's precision (`f32`, `int8x16`, `int8x8`); `None` for the expert. Absent in
    /// older files: read as `None`.
    #[serde(default)]
    pub precision: Option<String>,
    /// Every episode, in order (absent in older files: read as empty).
    #[serde(default)]
    pub per_episode: Vec<EpisodeRecord>,
}

impl Record {
    /// The record as a JSON object with exactly the keys of the JSON schema (see the README).
    pub fn to_json(&self) -> Value {
        // A struct of strings, numbers and options always serialises.
        serde_json::to_value(self).unwrap_or(Value::Null)
    }

    /// Reads a record back; a missing or ill-typed key is named.
    pub fn from_json(value: &Value) -> Result<Self> {
        serde_path_to_error::deserialize(value).map_err(|e| anyhow::anyhow!("record: {e}"))
    }

    /// What identifies a record in a file: one record per (task, policy, target, board).
    pub fn key(&self) -> (&str, &str, &str, Option<&str>) {
        (&self.task, &self.policy, &self.target, self.board.as_deref())
    }
}

/// Parses a JSON file's text: an array of records, or one record.
pub fn parse_records(text: &str) -> Result<Vec<Record>> {
    let value: Value = serde_json::from_str(text).context("not JSON")?;
    match value {
        Value::Array(items) => {
            items.iter().enumerate().map(|(i, v)| Record::from_json(v).with_context(|| format!("record {i}"))).collect()
        }
        one => Ok(vec![Record::from_json(&one)?]),
    }
}

/// Reads the records of a JSON file.
pub fn read_records(path: &Path) -> Result<Vec<Record>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_records(&text).with_context(|| format!("{} is not a file of records", path.display()))
}

/// Writes `record` into the JSON array at `path`: a record with the same (task, policy,
/// target, board) is replaced, others are kept, so one file can collect several runs. A missing
/// file is created; a file that is not a list of records is an error (it is never
/// overwritten).
pub fn merge_into_file(path: &Path, record: &Record) -> Result<()> {
    let mut records = if path.exists() { read_records(path)? } else { Vec::new() };
    match records.iter_mut().find(|r| r.key() == record.key()) {
        Some(slot) => *slot = record.clone(),
        None => records.push(record.clone()),
    }
    let text = serde_json::to_string_pretty(&records)? + "\n";
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Groups the digits of a whole number by three with spaces (`14 555 680`).
fn grouped(value: f64) -> String {
    let digits = format!("{:.0}", value.abs());
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(' ');
        }
        out.push(c);
    }
    if value < 0.0 {
        out.insert(0, '-');
    }
    out
}

fn or_dash(value: Option<f64>, f: impl Fn(f64) -> String) -> String {
    value.map_or_else(|| "—".to_string(), f)
}

/// The markdown table's header and separator lines.
pub fn table_header() -> String {
    "| task | policy | target | episodes | success rate (95 % CI) | mean score | evals/action | host µs/action | MCU instructions/action | MCU peak instructions/step |\n\
     | --- | --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |"
        .to_string()
}

/// One markdown table row.
pub fn table_row(r: &Record) -> String {
    format!(
        "| {} | {} | {} | {} | {:.3} [{:.3}, {:.3}] | {:.3} | {} | {} | {} | {} |",
        r.task,
        r.policy,
        match &r.board {
            Some(board) => format!("{} ({board})", r.target),
            None => r.target.clone(),
        },
        r.episodes,
        r.success_rate,
        r.ci95.0,
        r.ci95.1,
        r.mean_score,
        or_dash(r.evals_per_action, |v| format!("{v:.3}")),
        or_dash(r.host_us_per_action, |v| format!("{v:.1}")),
        or_dash(r.mcu_instructions_per_action, grouped),
        or_dash(r.mcu_peak_instructions_per_step, grouped),
    )
}

/// A markdown table of `records`, grouped by task (tasks in the order they first appear,
/// rows within a task in the order given), ending in a newline. Grouping keeps a task's rows
/// together when a later run adds a policy to a file that already holds other tasks.
pub fn render_table(records: &[Record]) -> String {
    let mut tasks: Vec<&str> = Vec::new();
    for r in records {
        if !tasks.contains(&r.task.as_str()) {
            tasks.push(&r.task);
        }
    }
    let mut ordered: Vec<&Record> = records.iter().collect();
    ordered.sort_by_key(|r| tasks.iter().position(|t| *t == r.task));
    let mut out = table_header();
    out.push('\n');
    for r in ordered {
        out.push_str(&table_row(r));
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Record {
        Record {
            task: "reach".into(),
            policy: "p".into(),
            target: "mcu".into(),
            episodes: 10,
            success_rate: 0.5,
            ci95: (0.2366, 0.7634),
            mean_score: 0.75,
            evals_per_action: Some(1.5),
            host_us_per_action: None,
            mcu_instructions_per_action: Some(14_555_680.0),
            mcu_peak_instructions_per_step: Some(14_555_000.0),
            board: Some("netduinoplus2".into()),
            precision: Some("int8x16".into()),
            per_episode: vec![EpisodeRecord {
                seed: 1000,
                success: true,
                score: 1.0,
                steps: 13,
                evals: Some(28),
                mcu_instructions: Some(189_223_000),
            }],
        }
    }

    #[test]
    fn json_round_trip_and_exact_keys() {
        let r = sample();
        let v = r.to_json();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        let mut expected: Vec<&str> = KEYS.iter().chain(&EXTRA_KEYS).copied().collect();
        expected.sort_unstable();
        assert_eq!(keys, expected);
        assert_eq!(Record::from_json(&v).unwrap(), r);
        assert_eq!(parse_records(&serde_json::to_string(&v).unwrap()).unwrap(), vec![r]);
    }

    /// Runs of one label on two boards are two records; a rerun on the same board replaces its own.
    #[test]
    fn records_of_two_boards_do_not_overwrite_each_other() {
        let dir = std::env::temp_dir().join(format!("sfp-eval-merge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.json");
        let on = |board: &str, rate: f64| Record { board: Some(board.into()), success_rate: rate, ..sample() };
        merge_into_file(&path, &on("netduinoplus2", 0.5)).unwrap();
        merge_into_file(&path, &on("mps2-an386", 0.6)).unwrap();
        merge_into_file(&path, &on("netduinoplus2", 0.7)).unwrap();
        let records = read_records(&path).unwrap();
        let rates: Vec<(Option<&str>, f64)> = records.iter().map(|r| (r.board.as_deref(), r.success_rate)).collect();
        assert_eq!(rates, [(Some("netduinoplus2"), 0.7), (Some("mps2-an386"), 0.6)]);
        assert!(table_row(&records[1]).contains("| mcu (mps2-an386) |"));
        // An older record without board or precision still reads.
        let mut old = sample().to_json();
        old.as_object_mut().unwrap().remove("board");
        old.as_object_mut().unwrap().remove("precision");
        assert_eq!(Record::from_json(&old).unwrap().board, None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn table_formats_missing_values_and_groups_digits() {
        let row = table_row(&sample());
        assert!(row.contains("| 14 555 680 |"), "{row}");
        assert!(row.contains("| — |"), "{row}");
        assert!(row.contains("0.500 [0.237, 0.763]"), "{row}");
        assert_eq!(grouped(999.0), "999");
        assert_eq!(grouped(1000.0), "1 000");
    }

    #[test]
    fn table_keeps_a_tasks_rows_together() {
        let row = |task: &str, policy: &str| Record { task: task.into(), policy: policy.into(), ..sample() };
        let records = [row("reach", "a"), row("pusht", "a"), row("reach", "b"), row("pusht", "b")];
        let table = render_table(&records);
        let order: Vec<(&str, &str)> = table
            .lines()
            .skip(2)
            .map(|l| {
                let f: Vec<&str> = l.split(" | ").collect();
                (f[0].trim_start_matches("| "), f[1])
            })
            .collect();
        assert_eq!(order, [("reach", "a"), ("reach", "b"), ("pusht", "a"), ("pusht", "b")]);
    }
}
