//! The `sfp-export` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use sfp_core::Model;
use sfp_export::{convert_f32, eval_golden, write_file, AlignedBytes, BlobSummary, Bundle, GoldenFile};

/// Turns a Shifted Flow Policy checkpoint into a flashable blob, and checks blobs against
/// reference outputs.
#[derive(Parser)]
#[command(name = "sfp-export", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert a checkpoint bundle (config.json + model.safetensors) into a blob.
    ///
    /// Every tensor name and shape is checked against the architecture config.json describes;
    /// the written blob is loaded once more with the device's loader before the command
    /// succeeds.
    Convert {
        /// Directory holding config.json and model.safetensors.
        bundle: PathBuf,
        /// Where to write the blob (conventionally *.sfp).
        #[arg(short, long)]
        output: PathBuf,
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
        Command::Convert { bundle, output } => {
            let bundle = Bundle::load(&bundle)?;
            let blob = convert_f32(&bundle)?;
            write_file(&output, &blob)?;
            println!("wrote {} ({} bytes)", output.display(), blob.len());
        }
        Command::Inspect { blob, tensors } => {
            let bytes = AlignedBytes::read(&blob)?;
            let summary = BlobSummary::new(bytes.as_bytes())?;
            println!("{summary}");
            if tensors {
                for (path, shape) in &summary.tensors {
                    println!("  {path} {shape}");
                }
            }
        }
        Command::Eval { blob, io, output } => {
            let bytes = AlignedBytes::read(&blob)?;
            let model = Model::from_blob(bytes.as_bytes())?;
            let file = GoldenFile::parse(&sfp_export::read_file(&io)?, model.config())?;
            let outputs = eval_golden(&model, &file)?;
            write_file(&output, &outputs.to_safetensors(model.config())?)?;
            println!("wrote {}", output.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
