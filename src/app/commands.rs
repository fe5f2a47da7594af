//! The editor's commands: one list for the menus, the toolbar and the keyboard, so a
//! menu item shows its shortcut and both run the same code (Rerun's `UICommand`).

use egui::{Key, KeyboardShortcut, Modifiers};

use super::editor::{AfterUnsaved, Editor};

/// Something the user can ask of the editor from a menu, a button or a key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UiCommand {
    New,
    Open,
    Save,
    SaveAs,
    ExportTake,
    Quit,
    Undo,
    Redo,
    Copy,
    Cut,
    Paste,
    Duplicate,
    Split,
    Delete,
    SelectAll,
    Generate,
    TogglePlay,
    FrameBack,
    FrameOn,
    Home,
    End,
    /// Cancels a running generation, else clears the selection.
    Cancel,
}

const fn cmd(key: Key) -> KeyboardShortcut {
    KeyboardShortcut::new(Modifiers::COMMAND, key)
}

const fn cmd_shift(key: Key) -> KeyboardShortcut {
    KeyboardShortcut::new(Modifiers::COMMAND.plus(Modifiers::SHIFT), key)
}

const fn plain(key: Key) -> KeyboardShortcut {
    KeyboardShortcut::new(Modifiers::NONE, key)
}

impl UiCommand {
    /// Every command, in the order their shortcuts are tried: a shortcut with Shift
    /// before the same one without (egui matches Ctrl+Z when Ctrl+Shift+Z is pressed).
    pub const ALL: [UiCommand; 22] = [
        UiCommand::Redo,
        UiCommand::Undo,
        UiCommand::SaveAs,
        UiCommand::Save,
        UiCommand::ExportTake,
        UiCommand::Open,
        UiCommand::New,
        UiCommand::Generate,
        UiCommand::Duplicate,
        UiCommand::Split,
        UiCommand::SelectAll,
        UiCommand::Copy,
        UiCommand::Cut,
        UiCommand::Paste,
        UiCommand::TogglePlay,
        UiCommand::FrameBack,
        UiCommand::FrameOn,
        UiCommand::Home,
        UiCommand::End,
        UiCommand::Delete,
        UiCommand::Cancel,
        UiCommand::Quit,
    ];

    /// The menu label.
    pub fn text(self) -> &'static str {
        match self {
            UiCommand::New => "New",
            UiCommand::Open => "Open…",
            UiCommand::Save => "Save",
            UiCommand::SaveAs => "Save as…",
            UiCommand::ExportTake => "Export take…",
            UiCommand::Quit => "Quit",
            UiCommand::Undo => "Undo",
            UiCommand::Redo => "Redo",
            UiCommand::Copy => "Copy",
            UiCommand::Cut => "Cut",
            UiCommand::Paste => "Paste at playhead",
            UiCommand::Duplicate => "Duplicate",
            UiCommand::Split => "Split at playhead",
            UiCommand::Delete => "Delete",
            UiCommand::SelectAll => "Select all",
            UiCommand::Generate => "Generate",
            UiCommand::TogglePlay => "Play / pause",
            UiCommand::FrameBack => "One frame back",
            UiCommand::FrameOn => "One frame on",
            UiCommand::Home => "Home",
            UiCommand::End => "End",
            UiCommand::Cancel => "Cancel",
        }
    }

    /// The keys that run it, the first shown in menus. Copy, cut and paste come as
    /// clipboard events from eframe (see [`Editor::shortcuts_ui`]), so they list none.
    pub fn shortcuts(self) -> &'static [KeyboardShortcut] {
        match self {
            UiCommand::New => const { &[cmd(Key::N)] },
            UiCommand::Open => const { &[cmd(Key::O)] },
            UiCommand::Save => const { &[cmd(Key::S)] },
            UiCommand::SaveAs => const { &[cmd_shift(Key::S)] },
            UiCommand::ExportTake => const { &[cmd(Key::E)] },
            UiCommand::Quit | UiCommand::Copy | UiCommand::Cut | UiCommand::Paste => &[],
            UiCommand::Undo => const { &[cmd(Key::Z)] },
            UiCommand::Redo => const { &[cmd_shift(Key::Z), cmd(Key::Y)] },
            UiCommand::Duplicate => const { &[cmd(Key::D)] },
            UiCommand::Split => const { &[cmd(Key::K)] },
            UiCommand::Delete => const { &[plain(Key::Delete), plain(Key::Backspace)] },
            UiCommand::SelectAll => const { &[cmd(Key::A)] },
            UiCommand::Generate => const { &[cmd(Key::Enter)] },
            UiCommand::TogglePlay => const { &[plain(Key::Space)] },
            UiCommand::FrameBack => const { &[plain(Key::ArrowLeft)] },
            UiCommand::FrameOn => const { &[plain(Key::ArrowRight)] },
            UiCommand::Home => const { &[plain(Key::Home)] },
            UiCommand::End => const { &[plain(Key::End)] },
            UiCommand::Cancel => const { &[plain(Key::Escape)] },
        }
    }

    /// A menu entry: the label with its shortcut; true when clicked.
    pub fn menu_button_ui(self, ui: &mut egui::Ui, enabled: bool) -> bool {
        let mut button = egui::Button::new(self.text());
        if let Some(s) = self.shortcuts().first() {
            button = button.shortcut_text(ui.ctx().format_shortcut(s));
        }
        ui.add_enabled(enabled, button).clicked()
    }
}

impl Editor {
    /// Runs `command` (from a menu, a button or a key).
    pub fn run_command(&mut self, command: UiCommand) {
        match command {
            UiCommand::New => self.guard_unsaved(AfterUnsaved::New),
            UiCommand::Open => self.open_dialog(),
            UiCommand::Save => self.save_or_ask(),
            UiCommand::SaveAs => self.save_as_dialog(),
            UiCommand::ExportTake => self.export_window.open = true,
            UiCommand::Quit => self.guard_unsaved(AfterUnsaved::Quit),
            UiCommand::Undo => self.undo(),
            UiCommand::Redo => self.redo(),
            UiCommand::Copy => self.copy_selection(),
            UiCommand::Cut => {
                self.copy_selection();
                self.delete_selection();
            }
            UiCommand::Paste => self.paste_at(self.playhead_secs),
            UiCommand::Duplicate => self.duplicate_selection(),
            UiCommand::Split => self.split_at_playhead(),
            UiCommand::Delete => self.delete_selection(),
            UiCommand::SelectAll => self.select_all(),
            UiCommand::Generate => self.generate(),
            UiCommand::TogglePlay => self.toggle_play(),
            UiCommand::FrameBack => self.step_frames(-1),
            UiCommand::FrameOn => self.step_frames(1),
            UiCommand::Home => self.seek(0.0),
            UiCommand::End => self.seek(self.doc.settings.duration_secs),
            UiCommand::Cancel => {
                if self.worker.is_busy() {
                    self.cancel_generation();
                } else {
                    self.selection.clear();
                }
            }
        }
    }

    /// The keyboard: every command whose shortcut was pressed this frame, in
    /// [`UiCommand::ALL`]'s order (none while a text field has the keys or a question is open).
    pub(super) fn shortcuts_ui(&mut self, ui: &mut egui::Ui) {
        if ui.ctx().egui_wants_keyboard_input() || self.modal.is_some() {
            return;
        }
        // eframe turns Ctrl+C / Ctrl+X / Ctrl+V into copy, cut and paste events.
        let (copy, cut, paste) = ui.input(|i| {
            let mut r = (false, false, false);
            for e in &i.events {
                match e {
                    egui::Event::Copy => r.0 = true,
                    egui::Event::Cut => r.1 = true,
                    egui::Event::Paste(_) => r.2 = true,
                    egui::Event::Key {
                        key: Key::C,
                        pressed: true,
                        modifiers,
                        ..
                    } if modifiers.command => r.0 = true,
                    egui::Event::Key {
                        key: Key::V,
                        pressed: true,
                        modifiers,
                        ..
                    } if modifiers.command => r.2 = true,
                    _ => {}
                }
            }
            r
        });
        for command in UiCommand::ALL {
            let pressed = match command {
                UiCommand::Copy => copy && !cut,
                UiCommand::Cut => cut,
                UiCommand::Paste => paste,
                _ => command
                    .shortcuts()
                    .iter()
                    .any(|s| ui.input_mut(|i| i.consume_shortcut(s))),
            };
            if pressed {
                self.run_command(command);
            }
        }
    }
}
