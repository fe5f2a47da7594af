//! Where the shipped data lives: the one place that decides the data root, whose
//! `models/` (denoisers, MiniLM, Silero VAD) and `assets/` (the CC0 human, speech, the
//! demo scene) every command, the editor and the encoders read.
//!
//! The root is chosen once per process, first match wins:
//! 1. `--data-dir` ([`set_data_dir`], before first use);
//! 2. the environment variable `MOCO_STUDIO_DATA`;
//! 3. `<exe>/../share/moco-studio`, where `scripts/install PREFIX` puts it, if it exists;
//! 4. the checkout this binary was built from (`CARGO_MANIFEST_DIR`), if it exists.
//!
//! A root given by flag or variable is used as given, so a wrong one is named in the
//! error rather than silently replaced by another. With no match the root is the
//! install location, for the error messages to name the place the data belongs.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The environment variable that points at a data root.
pub const DATA_ENV: &str = "MOCO_STUDIO_DATA";

/// How to put the data where it is looked for; appended to "not found" errors.
pub const FIX: &str = "run `bash scripts/setup` in the checkout (then `bash scripts/install PREFIX` to install), \
     set MOCO_STUDIO_DATA to a folder holding models/ and assets/, or pass --data-dir";

/// Why the data root is where it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Flag,
    Env,
    Installed,
    Checkout,
    /// Nothing found; the install location, for messages to name.
    Missing,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Source::Flag => "--data-dir",
            Source::Env => DATA_ENV,
            Source::Installed => "installed next to the executable",
            Source::Checkout => "the source checkout",
            Source::Missing => "not found",
        })
    }
}

/// The resolved data root.
#[derive(Clone, Debug)]
pub struct DataRoot {
    pub root: PathBuf,
    pub source: Source,
}

impl DataRoot {
    /// `<root>/models`.
    pub fn models(&self) -> PathBuf {
        self.root.join("models")
    }

    /// `<root>/assets`.
    pub fn assets(&self) -> PathBuf {
        self.root.join("assets")
    }
}

static ROOT: OnceLock<DataRoot> = OnceLock::new();
static FLAG: OnceLock<PathBuf> = OnceLock::new();

/// Sets the root from `--data-dir`; returns false when it was already resolved (too late).
pub fn set_data_dir(dir: PathBuf) -> bool {
    ROOT.get().is_none() && FLAG.set(dir).is_ok()
}

/// The data root, resolved on first use.
pub fn data_root() -> &'static DataRoot {
    ROOT.get_or_init(|| {
        let env = std::env::var_os(DATA_ENV).filter(|v| !v.is_empty()).map(PathBuf::from);
        let exe = std::env::current_exe().ok().and_then(|e| installed_root(&e));
        let checkout = Path::new(env!("CARGO_MANIFEST_DIR"));
        resolve(FLAG.get().cloned(), env, exe, checkout)
    })
}

/// The models folder, `<root>/models`.
pub fn models_dir() -> PathBuf {
    data_root().models()
}

/// The assets folder, `<root>/assets`.
pub fn assets_dir() -> PathBuf {
    data_root().assets()
}

/// `<exe dir>/../share/moco-studio` (symlinks to the binary followed).
fn installed_root(exe: &Path) -> Option<PathBuf> {
    let exe = exe.canonicalize().unwrap_or_else(|_| exe.to_path_buf());
    Some(exe.parent()?.parent()?.join("share/moco-studio"))
}

/// The order of [`data_root`], apart from the process state it reads.
pub fn resolve(flag: Option<PathBuf>, env: Option<PathBuf>, installed: Option<PathBuf>, checkout: &Path) -> DataRoot {
    if let Some(root) = flag {
        return DataRoot {
            root,
            source: Source::Flag,
        };
    }
    if let Some(root) = env {
        return DataRoot {
            root,
            source: Source::Env,
        };
    }
    if let Some(root) = installed.as_ref().filter(|r| r.is_dir()) {
        return DataRoot {
            root: root.clone(),
            source: Source::Installed,
        };
    }
    if checkout.join("models").is_dir() || checkout.join("assets").is_dir() {
        return DataRoot {
            root: checkout.to_path_buf(),
            source: Source::Checkout,
        };
    }
    DataRoot {
        root: installed.unwrap_or_else(|| PathBuf::from("/usr/local/share/moco-studio")),
        source: Source::Missing,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_then_env_then_installed_then_checkout() {
        let dir = tempfile::tempdir().unwrap();
        let installed = dir.path().join("share/moco-studio");
        let checkout = dir.path().join("checkout");
        std::fs::create_dir_all(checkout.join("models")).unwrap();
        let r = |f: Option<&str>, e: Option<&str>| {
            resolve(
                f.map(PathBuf::from),
                e.map(PathBuf::from),
                Some(installed.clone()),
                &checkout,
            )
        };
        assert_eq!(r(Some("/f"), Some("/e")).root, PathBuf::from("/f"));
        assert_eq!(r(Some("/f"), Some("/e")).source, Source::Flag);
        assert_eq!(r(None, Some("/e")).source, Source::Env);
        // No install yet: the checkout.
        assert_eq!(r(None, None).source, Source::Checkout);
        std::fs::create_dir_all(&installed).unwrap();
        let got = r(None, None);
        assert_eq!((got.root.clone(), got.source), (installed.clone(), Source::Installed));
        assert_eq!(got.models(), installed.join("models"));
        // Neither: the install location is named.
        std::fs::remove_dir_all(&installed).unwrap();
        let got = resolve(None, None, Some(installed.clone()), &dir.path().join("gone"));
        assert_eq!((got.root, got.source), (installed, Source::Missing));
    }
}
