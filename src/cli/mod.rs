//! The `moco` command line.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use crate::body::Skeleton;
use crate::motion::Motion;

#[derive(Parser, Debug)]
#[command(
    name = "moco",
    version,
    about = "MOCO Studio: multi-modal controlled coherent motion synthesis"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Build training datasets from the shared mocap archives.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Render a motion file (BVH or BEAT2 .npz) as stick-figure PNGs, retargeted onto the
    /// SMPL-X skeleton, for checking by eye.
    Stick {
        /// A .bvh or .npz file.
        input: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Number of frames to draw.
        #[arg(long, default_value_t = 6)]
        frames: usize,
        /// First and last second to draw (default: the whole clip).
        #[arg(long, num_args = 2, value_names = ["START_SECS", "END_SECS"])]
        span: Option<Vec<f32>>,
        /// Mirror left/right before drawing.
        #[arg(long)]
        mirror: bool,
    },
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Read the shared archives and write training shards.
    Build(crate::motion::dataset::BuildArgs),
}

/// Loads a motion file onto our skeleton, by extension.
pub fn load_motion(path: &Path, skeleton: &Skeleton) -> Result<Motion> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    Ok(match ext.as_str() {
        "bvh" => crate::motion::retarget::load_bvh_motion(path, skeleton)?,
        "npz" => crate::motion::npz::load_beat2(path, skeleton)?,
        _ => bail!("{}: unknown motion file type (expected .bvh or .npz)", path.display()),
    })
}

/// Runs the command line; no subcommand opens the editor.
pub fn run(cli: Cli) -> Result<()> {
    let skeleton = Skeleton::rest();
    match cli.command {
        None => crate::app::run_editor(),
        Some(Command::Dataset {
            command: DatasetCommand::Build(args),
        }) => {
            let summary = crate::motion::dataset::build(&args)?;
            println!("{}", summary.report());
            Ok(())
        }
        Some(Command::Stick {
            input,
            out,
            frames,
            span,
            mirror,
        }) => {
            let mut m = load_motion(&input, &skeleton)?;
            if let Some(span) = span {
                let a = ((span[0] * m.fps) as usize).min(m.frame_count().saturating_sub(1));
                let b = ((span[1] * m.fps).ceil() as usize).clamp(a + 1, m.frame_count());
                m = m.slice(a..b);
            }
            if mirror {
                m = m.mirrored();
            }
            crate::render::stick::render_stick_png(&m, &skeleton, frames, &out)
                .with_context(|| format!("writing {}", out.display()))?;
            println!(
                "{}: {} frames at {} fps → {}",
                input.display(),
                m.frame_count(),
                m.fps,
                out.display()
            );
            Ok(())
        }
    }
}
