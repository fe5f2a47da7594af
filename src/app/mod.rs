//! The editor (egui). Until the editor lands this is a window that says what the
//! command line can do.

use anyhow::{anyhow, Result};

struct Placeholder;

impl eframe::App for Placeholder {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        egui::CentralPanel::default().show(ui, |ui| {
            ui.heading("MOCO Studio");
            ui.label("The timeline editor is on its way. Meanwhile the command line works:");
            ui.monospace("moco dataset build   moco stick FILE --out PNG   moco --help");
        });
    }
}

/// Opens the editor window.
pub fn run_editor() -> Result<()> {
    let options = eframe::NativeOptions::default();
    eframe::run_native("MOCO Studio", options, Box::new(|_cc| Ok(Box::new(Placeholder))))
        .map_err(|e| anyhow!("cannot open the editor window: {e}"))
}
