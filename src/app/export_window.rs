//! The export window's state, held by the editor, and the default human that export and
//! the 3D viewport load once. Apart from export_ui so that the editor holding them does not
//! import the window that takes `&mut Editor`.

use std::path::PathBuf;
use std::sync::Arc;

use crate::body::character::Character;
use crate::export::rig::Rig;

/// The export window's own state (a loaded rig is not part of the document).
#[derive(Default)]
pub struct ExportWindow {
    pub open: bool,
    pub(super) rig: Option<(PathBuf, Arc<Rig>)>,
}

/// The default human of the data root, loaded once.
pub fn default_character(cache: &mut Option<Result<Arc<Character>, String>>) -> Result<Arc<Character>, String> {
    cache
        .get_or_insert_with(|| {
            let assets = crate::resources::assets_dir();
            Character::default_human(&assets)
                .map(Arc::new)
                .map_err(|e| e.to_string())
        })
        .clone()
}
