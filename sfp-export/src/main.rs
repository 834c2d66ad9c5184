//! The `sfp-export` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use sfp_core::blob::Precision;
use sfp_core::Model;
use sfp_export::{convert_bundle, eval_golden, write_file, AlignedBytes, BlobSummary, CalibrationSource, GoldenFile};

/// Turns a Shifted Flow Policy checkpoint into a flashable blob, and checks blobs against
/// reference outputs.
#[derive(Parser)]
#[command(name = "sfp-export", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Weight format of a quantised blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Quantize {
    /// int8 weights, one scale per output channel.
    Int8,
}

/// Activation width of a quantised blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Activations {
    /// 16-bit activations (int8x16, TFLite Micro's "16x8").
    #[value(name = "16")]
    Bits16,
    /// 8-bit activations (int8x8).
    #[value(name = "8")]
    Bits8,
}

/// The blob precision the flags ask for: the one place the CLI maps flags to a precision.
fn precision(quantize: Option<Quantize>, activations: Activations) -> Precision {
    match (quantize, activations) {
        (None, _) => Precision::F32,
        (Some(Quantize::Int8), Activations::Bits16) => Precision::Int8x16,
        (Some(Quantize::Int8), Activations::Bits8) => Precision::Int8x8,
    }
}

#[derive(Subcommand)]
enum Command {
    /// Convert a checkpoint bundle (config.json + model.safetensors) into a blob.
    ///
    /// Every tensor name and shape is checked against the architecture config.json describes;
    /// the written blob is loaded once more with the device's loader before the command
    /// succeeds.
    ///
    /// With --quantize int8: int8 weights (one scale per output channel) and 16-bit
    /// activations (or 8-bit with --activations 8), calibrated on --calib or, without it, on
    /// the float sampler's own path over observations inside the normaliser's range.
    Convert {
        /// Directory holding config.json and model.safetensors.
        bundle: PathBuf,
        /// Where to write the blob (conventionally *.sfp).
        #[arg(short, long)]
        output: PathBuf,
        /// Quantise the network's weights.
        #[arg(long, value_enum)]
        quantize: Option<Quantize>,
        /// Calibration inputs: a SPEC §6 file with net.sample, net.timestep, net.global_cond.
        #[arg(long, value_name = "FILE", requires = "quantize")]
        calib: Option<PathBuf>,
        /// Activation width of a quantised blob: 16 (default, the accurate choice on
        /// Cortex-M4/M7) or 8 (half the activation RAM, less accurate).
        #[arg(long, value_enum, value_name = "BITS", default_value = "16", requires = "quantize")]
        activations: Activations,
    },
    /// Print a blob's config, parameter count, MACs per step, size and working memory.
    Inspect {
        /// The blob.
        blob: PathBuf,
        /// Also list every tensor with its shape.
        #[arg(long)]
        tensors: bool,
    },
    /// Run a blob on the inputs of a golden I/O file and write the outputs.
    ///
    /// Reads net.sample/net.timestep/net.global_cond and/or roll.obs/roll.noise (whichever are
    /// present) and writes net.velocity and/or roll.action. Reference outputs in the input
    /// file are ignored; compare them with your own tool, or see the README.
    Eval {
        /// The blob.
        blob: PathBuf,
        /// Golden I/O file (safetensors, SPEC §6 names).
        #[arg(long)]
        io: PathBuf,
        /// Where to write the outputs (safetensors).
        #[arg(short, long)]
        output: PathBuf,
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Convert { bundle, output, quantize, calib, activations } => {
            let converted = convert_bundle(&bundle, precision(quantize, activations), calib.as_deref())?;
            if let CalibrationSource::Sampler { episodes, steps } = converted.calibration {
                sfp_export::outln!(
                    "no --calib given: calibrated on the float sampler's own path \
                     ({episodes} episodes × {steps} steps, observations inside the normaliser's range)"
                );
            }
            if converted.calibration != CalibrationSource::None {
                sfp_export::outln!("calibration: {} network evaluations observed", converted.evaluations);
            }
            for site in &converted.degenerate_sites {
                eprintln!("warning: activation at {site:?} is constantly zero; using the fallback scale (range ±1)");
            }
            let blob = converted.blob;
            write_file(&output, &blob)?;
            sfp_export::outln!("wrote {} ({} bytes)", output.display(), blob.len());
        }
        Command::Inspect { blob, tensors } => {
            let bytes = AlignedBytes::read(&blob)?;
            let summary = BlobSummary::new(bytes.as_bytes())?;
            let mut text = format!("{summary}\n{}\n", sfp_export::boards::table(&summary));
            if tensors {
                for (path, shape, dtype) in &summary.tensors {
                    text.push_str(&format!("  {path} {shape} {dtype:?}\n"));
                }
            }
            sfp_export::stdout::print(&text)?;
        }
        Command::Eval { blob, io, output } => {
            let bytes = AlignedBytes::read(&blob)?;
            let model = Model::from_blob(bytes.as_bytes())?;
            let file = GoldenFile::parse_for(&sfp_export::read_file(&io)?, model.config(), model.sampler())?;
            let outputs = eval_golden(&model, &file)?;
            if let Some(net) = &file.net {
                let skipped = sfp_export::golden::unscheduled_items(&model, net);
                if !skipped.is_empty() {
                    eprintln!(
                        "warning: net items {skipped:?} have time vectors off the schedule tau^0 … tau^(W-1); \
                         a quantised blob tabulates time conditioning for the schedule only, so their \
                         net.velocity rows are NaN"
                    );
                }
            }
            write_file(&output, &outputs.to_safetensors(model.config())?)?;
            sfp_export::outln!("wrote {}", output.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        // Every error here is bad input (a missing or broken bundle, blob or golden file) or
        // I/O: exit status 2, with the cause chain (the CLIs' shared convention, README).
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
