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
        /// Calibration inputs: a docs/spec.md §6 file with net.sample, net.timestep, net.global_cond.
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
    /// Run a blob on the inputs of a golden I/O file, print its error against the file's
    /// reference outputs, and optionally write its outputs.
    ///
    /// Reads net.sample/net.timestep/net.global_cond and/or roll.obs/roll.noise (whichever are
    /// present; docs/spec.md §6), runs the network and/or the sampler, and compares with
    /// net.velocity and/or roll.action where the file has them: max |error| and RMSE, absolute
    /// and as a fraction of the action range (the raw width the normaliser maps onto [-1, 1];
    /// 2 in the network's normalised space). Exits 1 when an error exceeds --tolerance, 2 on
    /// bad input. Write a golden file for your own bundle with
    /// `python -m sfp_train.golden --bundle DIR -o io.safetensors`.
    Eval {
        /// The blob.
        blob: PathBuf,
        /// Golden I/O file (safetensors, docs/spec.md §6 names).
        #[arg(long)]
        io: PathBuf,
        /// Where to write the outputs (safetensors); not written when left out.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Largest accepted max |error| as a fraction of the action range, for every output.
        /// Default by the blob's precision, net.velocity / roll.action: f32 1e-3 / 1e-3,
        /// int8x16 0.1 / 0.02, int8x8 0.5 / 0.05 (about twice the worst the bundled policies
        /// measure).
        #[arg(long, value_name = "FRACTION")]
        tolerance: Option<f64>,
    },
    /// Run two blobs of the same policy (e.g. f32 and int8) on a golden file's inputs and
    /// print how far the second's outputs are from the first's.
    ///
    /// Both blobs must have the same config and sampler. Errors are measured as in `eval`,
    /// the first blob's outputs taken as the reference; net items a quantised blob cannot
    /// evaluate (time vectors off its schedule) are skipped. Exits 1 when an error exceeds
    /// --tolerance, 2 on bad input.
    Compare {
        /// The reference blob (e.g. the f32 export).
        a: PathBuf,
        /// The blob to check against it (e.g. the int8 export).
        b: PathBuf,
        /// Golden I/O file whose inputs both blobs run on (reference outputs in it are ignored).
        #[arg(long)]
        io: PathBuf,
        /// Largest accepted max |error| as a fraction of the action range, for every output;
        /// default that of the less precise blob (as for `eval`).
        #[arg(long, value_name = "FRACTION")]
        tolerance: Option<f64>,
    },
}

/// Prints each error and whether it is within its tolerance (`tolerance`, or the default of
/// the less precise of `precisions` for that output); true when all are.
fn report_errors(
    errors: &[sfp_export::golden::OutputError],
    tolerance: Option<f64>,
    precisions: &[Precision],
) -> anyhow::Result<bool> {
    let mut pass = true;
    for e in errors {
        let (limit, source) = match tolerance {
            Some(t) => (t, "--tolerance".to_string()),
            None => precisions
                .iter()
                .map(|&p| (sfp_export::golden::default_tolerance(p, e.name), format!("{p:?} default")))
                .fold((0.0, String::new()), |best, next| if next.0 > best.0 { next } else { best }),
        };
        let ok = e.max_rel <= limit;
        pass &= ok;
        sfp_export::outln!("{e}: {} (tolerance {limit:.1e}, {source})", if ok { "ok" } else { "FAIL" });
    }
    sfp_export::outln!("{}", if pass { "pass" } else { "FAIL: an error exceeds its tolerance" });
    Ok(pass)
}

fn check_tolerance(tolerance: Option<f64>) -> anyhow::Result<()> {
    match tolerance {
        Some(t) if !(t.is_finite() && t >= 0.0) => {
            anyhow::bail!("--tolerance must be a non-negative number, got {t}")
        }
        _ => Ok(()),
    }
}

/// Whether the command's check passed (exit 0) or not (exit 1).
type Verdict = bool;

fn run(cli: Cli) -> anyhow::Result<Verdict> {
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
        Command::Eval { blob, io, output, tolerance } => {
            check_tolerance(tolerance)?;
            let bytes = AlignedBytes::read(&blob)?;
            let model = Model::from_blob(bytes.as_bytes())?;
            let file = GoldenFile::parse_for(&sfp_export::read_file(&io)?, model.config(), model.sampler())?;
            let outputs = eval_golden(&model, &file)?;
            let skipped = file.net.as_ref().map(|net| sfp_export::golden::unscheduled_items(&model, net));
            if let Some(skipped) = skipped.as_ref().filter(|s| !s.is_empty()) {
                eprintln!(
                    "warning: net items {skipped:?} have time vectors off the schedule tau^0 … tau^(W-1); \
                     a quantised blob tabulates time conditioning for the schedule only, so their \
                     net.velocity rows are NaN (and are not compared)"
                );
            }
            if let Some(output) = &output {
                write_file(output, &outputs.to_safetensors(model.config())?)?;
                sfp_export::outln!("wrote {}", output.display());
            }
            let errors = sfp_export::golden::output_errors(
                &model,
                &outputs,
                file.net_velocity.as_deref(),
                file.roll_action.as_deref(),
                skipped.as_deref().unwrap_or(&[]),
            );
            if errors.is_empty() {
                sfp_export::outln!(
                    "{} has no reference outputs (net.velocity, roll.action): nothing to compare",
                    io.display()
                );
                return Ok(true);
            }
            return report_errors(&errors, tolerance, &[model.precision()]);
        }
        Command::Compare { a, b, io, tolerance } => {
            check_tolerance(tolerance)?;
            let (bytes_a, bytes_b) = (AlignedBytes::read(&a)?, AlignedBytes::read(&b)?);
            let model_a = Model::from_blob(bytes_a.as_bytes()).map_err(|e| anyhow::anyhow!("{}: {e}", a.display()))?;
            let model_b = Model::from_blob(bytes_b.as_bytes()).map_err(|e| anyhow::anyhow!("{}: {e}", b.display()))?;
            if model_a.config() != model_b.config() || model_a.sampler() != model_b.sampler() {
                anyhow::bail!(
                    "{} and {} are not the same policy: config {:?} / {:?}, sampler {:?} / {:?}",
                    a.display(),
                    b.display(),
                    model_a.config(),
                    model_b.config(),
                    model_a.sampler(),
                    model_b.sampler()
                );
            }
            let file = GoldenFile::parse_for(&sfp_export::read_file(&io)?, model_a.config(), model_a.sampler())?;
            let (out_a, out_b) = (eval_golden(&model_a, &file)?, eval_golden(&model_b, &file)?);
            let mut skipped = Vec::new();
            if let Some(net) = &file.net {
                skipped = sfp_export::golden::unscheduled_items(&model_a, net);
                skipped.extend(sfp_export::golden::unscheduled_items(&model_b, net));
                skipped.sort_unstable();
                skipped.dedup();
            }
            let errors = sfp_export::golden::output_errors(
                &model_a,
                &out_b,
                out_a.net_velocity.as_ref().map(|(_, v)| v.as_slice()),
                out_a.roll_action.as_ref().map(|(_, v)| v.as_slice()),
                &skipped,
            );
            let (pa, pb) = (model_a.precision(), model_b.precision());
            sfp_export::outln!("{} ({pb:?}) against {} ({pa:?}):", b.display(), a.display());
            return report_errors(&errors, tolerance, &[pa, pb]);
        }
    }
    Ok(true)
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        // A check that ran and found an error beyond the tolerance (eval, compare).
        Ok(false) => ExitCode::from(1),
        // Every error here is bad input (a missing or broken bundle, blob or golden file) or
        // I/O: exit status 2, with the cause chain (the CLIs' shared convention, README).
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
