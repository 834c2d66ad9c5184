//! `sfp-tasks`: write expert demonstrations and measure the experts.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::{Parser, Subcommand};
use sfp_tasks::demos::{Demos, Format};
use sfp_tasks::eval::{episode_seed, summarise};
use sfp_tasks::{Episode, EpisodeResult, TaskKind};

#[derive(Parser)]
#[command(name = "sfp-tasks", about = "Closed-loop evaluation tasks: expert demonstrations and expert success rates")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write N successful expert episodes (seeds S, S+1, ...; failures are dropped and reported).
    Demos {
        /// Which task.
        #[arg(long, value_enum)]
        task: TaskKind,
        /// Successful episodes to write (at least 1: a file without episodes is not a dataset).
        #[arg(short = 'n', long, default_value_t = 100,
              value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        episodes: usize,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output: a .safetensors file, or the dataset directory of `--format lerobot|zarr`.
        #[arg(short = 'o', long)]
        output: PathBuf,
        /// File format (the trainer reads all three).
        #[arg(long, value_enum, default_value_t = Format::Safetensors)]
        format: Format,
        /// Worker threads (episodes run in parallel; each episode is single-threaded and the file
        /// does not depend on this).
        #[arg(long, default_value_t = 1)]
        jobs: usize,
    },
    /// Run the expert for N episodes (seeds S..S+N) and print its success rate, Wilson 95% CI and
    /// mean score.
    ExpertEval {
        /// Which task.
        #[arg(long, value_enum)]
        task: TaskKind,
        /// Episodes.
        #[arg(short = 'n', long, default_value_t = 50)]
        episodes: usize,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Worker threads.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Print one line per episode.
        #[arg(long)]
        verbose: bool,
    },
}

/// Runs expert episodes for `seeds` on `jobs` threads; results in seed order.
fn run_many(task: TaskKind, seeds: &[u64], jobs: usize) -> Vec<Episode> {
    let jobs = jobs.max(1).min(seeds.len().max(1));
    let chunks: Vec<&[u64]> = seeds.chunks(seeds.len().div_ceil(jobs).max(1)).collect();
    std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .iter()
            .map(|chunk| s.spawn(move || chunk.iter().map(|&seed| task.expert_episode(seed)).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("worker panicked")).collect()
    })
}

/// The expert failed too often for the demonstrations asked for: a failed check (exit 1),
/// not bad input.
#[derive(Debug, thiserror::Error)]
#[error("only {kept} of {wanted} episodes succeeded in {tries} tries")]
struct TooFewSuccesses {
    kept: usize,
    wanted: usize,
    tries: usize,
}

/// `println!` for `run`: a reader that stopped early (`| head`) ends the output instead of
/// panicking, as `println!` does on a closed pipe (the same rule as `sfp_export::stdout`, which
/// this crate does not depend on).
macro_rules! outln {
    ($($arg:tt)*) => {
        print_stdout(&format!("{}\n", format_args!($($arg)*)))?
    };
}

fn print_stdout(text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

/// Exit status 0 ok, 1 a failed check, 2 bad input or an error, with the cause chain.
fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(if e.is::<TooFewSuccesses>() { 1 } else { 2 })
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demos { task, episodes, seed, output, format, jobs } => {
            let start = Instant::now();
            let mut kept: Vec<Episode> = Vec::with_capacity(episodes);
            let mut dropped = Vec::new();
            let mut next = 0usize;
            let max_tries = 3 * episodes + 10;
            while kept.len() < episodes {
                if next >= max_tries {
                    return Err(TooFewSuccesses { kept: kept.len(), wanted: episodes, tries: max_tries }.into());
                }
                let batch = (episodes - kept.len()).min(max_tries - next);
                let seeds: Vec<u64> = (next..next + batch).map(|i| episode_seed(seed, i)).collect();
                next += batch;
                for ep in run_many(task, &seeds, jobs) {
                    if ep.success && kept.len() < episodes {
                        kept.push(ep);
                    } else if !ep.success {
                        dropped.push(ep.seed);
                    }
                }
            }
            let proto = task.make();
            let mut demos =
                Demos::from_episodes(proto.name(), proto.obs_dim(), proto.action_dim(), proto.camera(), &kept);
            demos.extra.insert("episodes".into(), kept.len().to_string());
            demos.extra.insert("first_seed".into(), seed.to_string());
            demos.extra.insert("dropped_seeds".into(), format!("{dropped:?}"));
            demos.write(format, &output)?;
            outln!(
                "{}: wrote {} episodes, {} steps to {} in {:.1} s; dropped {} failed episode(s) {:?}",
                proto.name(),
                kept.len(),
                demos.len(),
                output.display(),
                start.elapsed().as_secs_f64(),
                dropped.len(),
                dropped
            );
        }
        Command::ExpertEval { task, episodes, seed, jobs, verbose } => {
            let start = Instant::now();
            let seeds: Vec<u64> = (0..episodes).map(|i| episode_seed(seed, i)).collect();
            let eps = run_many(task, &seeds, jobs);
            let results: Vec<EpisodeResult> = eps
                .iter()
                .map(|e| EpisodeResult { seed: e.seed, success: e.success, score: e.score, steps: e.actions.len() })
                .collect();
            if verbose {
                for r in &results {
                    outln!("seed {:>6}: success {:<5} score {:.3} steps {}", r.seed, r.success, r.score, r.steps);
                }
            }
            let summary = summarise(task.make().name(), results);
            let steps: usize = summary.per_episode.iter().map(|e| e.steps).sum();
            outln!("{summary}");
            outln!(
                "{} episodes, {steps} steps in {:.1} s (seeds {seed}..{})",
                episodes,
                start.elapsed().as_secs_f64(),
                seed + episodes as u64
            );
        }
    }
    Ok(())
}
