//! The build check `firmware-sim/build-firmware` runs on every board image: the arena region
//! of the board's `memory.x` (`ARENA`) must hold the policies of its `sized-for` list (the
//! default test fixture: a guard against shrinking the region) in every precision the build
//! runs (`SFP_BUILD`). Users' own policies are not checked here: any blob that fits runs, and
//! one that does not is refused when it is run ([`crate::fit`]).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sfp_core::blob::Precision;
use sfp_core::Model;

use crate::elf::Firmware;

/// One policy's need in one precision.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Need {
    /// The policy directory (its `config.json`).
    pub policy: PathBuf,
    /// The precision.
    pub precision: Precision,
    /// f32 words of arena a blob of it needs.
    pub words: usize,
}

/// The outcome: the arena's capacity and every need, largest first.
#[derive(Clone, Debug)]
pub struct BuildCheck {
    /// The arena's capacity in f32 words.
    pub arena_words: usize,
    /// Every (policy, precision) need, largest first.
    pub needs: Vec<Need>,
}

impl BuildCheck {
    /// Whether the arena holds the largest need.
    pub fn fits(&self) -> bool {
        self.needs.first().is_none_or(|n| n.words <= self.arena_words)
    }
}

impl fmt::Display for BuildCheck {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "arena: {} words ({} bytes)", self.arena_words, 4 * self.arena_words)?;
        for n in &self.needs {
            let verdict = if n.words <= self.arena_words { "fits" } else { "DOES NOT FIT" };
            writeln!(
                f,
                "  {:<8} {:<24} needs {:>6} words: {verdict}",
                n.precision.name(),
                n.policy.display(),
                n.words
            )?;
        }
        Ok(())
    }
}

/// Checks the image at `firmware` against the policies in `sized_for`.
pub fn check_build(firmware: &Path, sized_for: &[PathBuf]) -> Result<BuildCheck> {
    let image = Firmware::read(firmware)?;
    let arena_words =
        image.arena_words.context("the image has no _sfp_arena_start/_sfp_arena_end (the ARENA region of memory.x)")?
            as usize;
    let precisions = image.precisions.context("the image has no SFP_BUILD (built without sfp-firmware?)")?;
    if sized_for.is_empty() {
        bail!("no policy to size the arena for");
    }
    let mut needs = Vec::new();
    for policy in sized_for {
        let path = policy.join("config.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let config = sfp_export::ConfigFile::parse(&text)
            .and_then(|c| c.model_config())
            .with_context(|| format!("{} is not a valid config", path.display()))?;
        for &precision in &precisions {
            let words = Model::arena_words(&config, precision)
                .with_context(|| format!("{}: no arena figure in {}", policy.display(), precision.name()))?;
            needs.push(Need { policy: policy.clone(), precision, words });
        }
    }
    needs.sort_by_key(|n| std::cmp::Reverse(n.words));
    Ok(BuildCheck { arena_words, needs })
}
