//! The `sfp-eval` command line: closed-loop evaluation of exported policies, result tables,
//! and pictures.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use sfp_core::{Model, SamplerKind};
use sfp_eval::blob::{check_shapes, random_task_blob, read_blob, small_config, tiny_config};
use sfp_eval::picture::{strip_picture, window_picture};
use sfp_eval::record::{merge_into_file, read_records, render_table, table_header, table_row};
use sfp_eval::run::{eval_expert, eval_host, eval_mcu, Evaluation, McuSetup};
use sfp_eval::Target;
use sfp_harness::Device;
use sfp_tasks::TaskKind;

/// Closed-loop evaluation of exported Shifted Flow Policies (host or emulated MCU), result
/// tables and pictures.
#[derive(Parser)]
#[command(name = "sfp-eval", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// The task's scripted expert (no blob).
    Expert,
}

/// Which policy: a blob, or the expert.
#[derive(Args)]
#[group(required = true, multiple = false)]
struct PolicyArgs {
    /// The policy blob (*.sfp).
    #[arg(long)]
    blob: Option<PathBuf>,
    /// A pseudo-policy instead of a blob.
    #[arg(long, value_enum)]
    policy: Option<PolicyKind>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DeviceKind {
    /// The firmware ELF in qemu-system-arm (mps2-an386, -icount shift=0).
    Qemu,
    /// A board on a serial port, flashed with the firmware and the blob.
    Serial,
    /// The firmware's device loop compiled into this process (no instruction counts).
    InProcess,
}

/// First evaluation seed by default: above the seeds of every bundled policy's demonstrations.
const EVAL_SEED: u64 = 1000;

/// Where `firmware-sim/build-firmware mps2-an386` builds the firmware, relative to the repository root.
const DEFAULT_FIRMWARE: &str = "firmware-sim/target/mps2-an386/thumbv7em-none-eabihf/release/mps2-an386";

/// How to reach the device for `--target mcu`.
#[derive(Args)]
struct DeviceArgs {
    /// Which device runs the policy.
    #[arg(long, value_enum, default_value = "qemu")]
    device: DeviceKind,
    /// The firmware ELF (for qemu; default $SFP_FIRMWARE, else
    /// firmware-sim/target/mps2-an386/thumbv7em-none-eabihf/release/mps2-an386).
    #[arg(long)]
    firmware: Option<PathBuf>,
    /// The QEMU executable (default $SFP_QEMU, else qemu-system-arm).
    #[arg(long)]
    qemu: Option<PathBuf>,
    /// The serial port of a board (with --device serial); opened and set up raw, 8N1.
    #[arg(long)]
    port: Option<PathBuf>,
    /// The serial port's baud rate (with --device serial).
    #[arg(long, default_value_t = sfp_harness::transport::DEFAULT_BAUD)]
    baud: u32,
    /// Longest wait for one reply, in seconds (a warm-up under emulation is the slowest).
    #[arg(long, default_value_t = 120)]
    timeout: u64,
    /// Devices (QEMU instances) run at once, each on a contiguous share of the episodes; the
    /// results do not depend on it.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
}

impl DeviceArgs {
    fn device(&self) -> Result<Device> {
        let from_env = |given: &Option<PathBuf>, var: &str, default: &str| {
            given.clone().or_else(|| std::env::var_os(var).map(PathBuf::from)).unwrap_or_else(|| PathBuf::from(default))
        };
        let firmware = from_env(&self.firmware, "SFP_FIRMWARE", DEFAULT_FIRMWARE);
        Ok(match self.device {
            DeviceKind::InProcess => Device::InProcess,
            DeviceKind::Qemu => {
                if !firmware.exists() {
                    bail!(
                        "no firmware ELF at {} (build it with `firmware-sim/build-firmware mps2-an386`, or pass --firmware)",
                        firmware.display()
                    );
                }
                Device::Qemu { qemu: from_env(&self.qemu, "SFP_QEMU", "qemu-system-arm"), firmware }
            }
            DeviceKind::Serial => Device::Serial {
                path: self.port.clone().context("--device serial needs --port <PATH>")?,
                baud: self.baud,
                firmware: firmware.exists().then_some(firmware),
            },
        })
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SamplerArg {
    /// The shifted sampler.
    Shifted,
    /// The chunked flow-matching baseline (--execute, --euler-steps).
    Chunked,
    /// Diffusion Policy's DDIM sampler (--execute; --euler-steps is its DDIM steps per plan).
    Ddim,
    /// Streaming Diffusion Policy (--execute; W / execute chunks must divide 100).
    Streaming,
}

#[derive(Subcommand)]
enum Command {
    /// Run N episodes of a task closed-loop with a policy; print a table row, and merge the
    /// record into --json (one record per task, policy label and target).
    Run {
        /// Which task.
        #[arg(long, value_enum)]
        task: TaskKind,
        #[command(flatten)]
        policy: PolicyArgs,
        /// Where the policy runs.
        #[arg(long, value_enum, default_value = "host")]
        target: Target,
        /// Episodes (seeds S, S+1, ...).
        #[arg(short = 'n', long, default_value_t = 50)]
        episodes: usize,
        /// First episode seed. The default, 1000, lies above the demonstration seeds every
        /// bundled policy was trained on (0–199), so a plain `run` evaluates on unseen starts.
        #[arg(long, default_value_t = EVAL_SEED)]
        seed: u64,
        /// JSON file of records to write (or update).
        #[arg(long)]
        json: Option<PathBuf>,
        /// The policy's name in the record (default: the blob's file stem, or `expert`).
        #[arg(long)]
        label: Option<String>,
        #[command(flatten)]
        device: DeviceArgs,
    },
    /// Print one markdown table of the records in several JSON files.
    Table {
        /// JSON files written by `run --json`.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Also write the table to this file.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// Draw a picture (PNG).
    Picture {
        #[command(subcommand)]
        picture: PictureCommand,
    },
    /// Write a random-initialised f32 blob shaped for a task (for tests and smoke runs).
    RandomBlob {
        /// Which task (fixes the observation and action sizes).
        #[arg(long, value_enum)]
        task: TaskKind,
        /// Window size W.
        #[arg(long, default_value_t = 8)]
        window: u32,
        /// Sampler.
        #[arg(long, value_enum, default_value = "shifted")]
        sampler: SamplerArg,
        /// Chunked / DDIM: actions executed per chunk.
        #[arg(long, default_value_t = 4)]
        execute: u32,
        /// Chunked: Euler steps (network evaluations) per chunk; DDIM: its DDIM steps.
        #[arg(long, default_value_t = 4)]
        euler_steps: u32,
        /// Weight seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The tiny test architecture (down_dims [8, 16], kernel 3) instead of the small one
        /// (down_dims [16, 32], kernel 5).
        #[arg(long)]
        tiny: bool,
        /// Where to write the blob.
        #[arg(short, long)]
        output: PathBuf,
    },
}

#[derive(Subcommand)]
enum PictureCommand {
    /// One host rollout with the policy's whole action window drawn at chosen steps.
    Window {
        /// Which task.
        #[arg(long, value_enum)]
        task: TaskKind,
        /// The policy blob.
        #[arg(long)]
        blob: PathBuf,
        /// Episode seed (default: the first evaluation seed, unseen in training).
        #[arg(long, default_value_t = EVAL_SEED)]
        seed: u64,
        /// Control steps whose windows to draw (comma-separated; default: --windows evenly spaced).
        #[arg(long, value_delimiter = ',')]
        steps: Option<Vec<usize>>,
        /// How many windows to draw when --steps is not given.
        #[arg(long, default_value_t = 5)]
        windows: usize,
        /// Image width and height in pixels.
        #[arg(long, default_value_t = 800)]
        size: u32,
        /// Output PNG.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// A strip of task snapshots over one episode.
    Strip {
        /// Which task.
        #[arg(long, value_enum)]
        task: TaskKind,
        #[command(flatten)]
        policy: PolicyArgs,
        /// Episode seed (default: the first evaluation seed, unseen in training).
        #[arg(long, default_value_t = EVAL_SEED)]
        seed: u64,
        /// Snapshots (4 to 6).
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Panel width and height in pixels.
        #[arg(long, default_value_t = 300)]
        panel: u32,
        /// Output PNG.
        #[arg(short, long)]
        output: PathBuf,
    },
}

fn label_of(label: Option<String>, blob: Option<&Path>) -> String {
    label.unwrap_or_else(|| match blob {
        Some(path) => path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into_owned()),
        None => "expert".to_string(),
    })
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run { task, policy, target, episodes, seed, json, label, device } => {
            let label = label_of(label, policy.blob.as_deref());
            let evaluation: Evaluation = match (&policy.blob, target) {
                (None, Target::Mcu) => bail!("the expert runs on the host only"),
                (None, Target::Host) => eval_expert(task, episodes, seed)?,
                (Some(path), target) => {
                    let blob = read_blob(path)?;
                    let model = Model::from_blob(blob.as_bytes())?;
                    check_shapes(&model, task)?;
                    match target {
                        Target::Host => {
                            // The host's fastest kernels read weights repacked once (bit-identical).
                            let mut words = vec![0.0; model.packed_words()];
                            let model = model.packed(&mut words)?;
                            eval_host(task.make().as_mut(), &model, episodes, seed, &label)?
                        }
                        Target::Mcu => {
                            let setup = McuSetup {
                                device: device.device()?,
                                timeout: Duration::from_secs(device.timeout),
                                jobs: device.jobs,
                            };
                            eval_mcu(task, path, blob.as_bytes(), &setup, (episodes, seed), &label)?
                        }
                    }
                }
            };
            eprintln!("{}", evaluation.summary);
            sfp_export::outln!("{}\n{}", table_header(), table_row(&evaluation.record));
            if let Some(path) = json {
                merge_into_file(&path, &evaluation.record)?;
            }
        }
        Command::Table { files, output } => {
            let mut records = Vec::new();
            for file in &files {
                records.extend(read_records(file)?);
            }
            let table = render_table(&records);
            sfp_export::stdout::print(&table)?;
            if let Some(path) = output {
                std::fs::write(&path, &table).with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        Command::Picture { picture: PictureCommand::Window { task, blob, seed, steps, windows, size, output } } => {
            let bytes = read_blob(&blob)?;
            let model = Model::from_blob(bytes.as_bytes())?;
            check_shapes(&model, task)?;
            let info = window_picture(task, &model, seed, steps.as_deref(), windows, size, &output)?;
            sfp_export::outln!(
                "{}: windows at steps {:?} of a {}-step episode ({}), {} rows each, written to {}",
                task.make().name(),
                info.drawn_steps,
                info.episode_steps,
                if info.success { "success" } else { "failure" },
                info.rows.first().copied().unwrap_or(0),
                output.display()
            );
        }
        Command::Picture { picture: PictureCommand::Strip { task, policy, seed, frames, panel, output } } => {
            let bytes = policy.blob.as_deref().map(read_blob).transpose()?;
            let model = bytes.as_ref().map(|b| Model::from_blob(b.as_bytes())).transpose()?;
            if let Some(model) = &model {
                check_shapes(model, task)?;
            }
            let info = strip_picture(task, model.as_ref(), seed, frames, panel, &output)?;
            sfp_export::outln!(
                "{}: snapshots at steps {:?} of a {}-step episode ({}), written to {}",
                task.make().name(),
                info.frame_steps,
                info.episode_steps,
                if info.success { "success" } else { "failure" },
                output.display()
            );
        }
        Command::RandomBlob { task, window, sampler, execute, euler_steps, seed, tiny, output } => {
            let sampler = match sampler {
                SamplerArg::Shifted => SamplerKind::Shifted,
                SamplerArg::Chunked => SamplerKind::Chunked { execute, euler_steps },
                SamplerArg::Ddim => SamplerKind::Ddim { execute, steps: euler_steps },
                SamplerArg::Streaming => SamplerKind::streaming(window, execute),
            };
            let config = if tiny { tiny_config(task, window)? } else { small_config(task, window)? };
            let blob = random_task_blob(task, &config, sampler, seed)?;
            std::fs::write(&output, &blob).with_context(|| format!("cannot write {}", output.display()))?;
            sfp_export::outln!(
                "wrote a random-initialised {:?} blob for {} ({} bytes) to {}",
                sampler,
                task.make().name(),
                blob.len(),
                output.display()
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        // Bad input or a failed run: exit status 2, with the cause chain (README: exit codes).
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
