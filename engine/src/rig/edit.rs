//! Edits of a rig file that keep what a person wrote: its comments, layout and mode,
//! written atomically and only when the result still loads as a rig (`ocellus mask`, the
//! web UI's mask editor).

use std::path::Path;

use super::Rig;

/// `original` (a rig file's text) with each named camera's `masks` set to its
/// rectangles (none: the key removed); comments and layout are kept.
pub fn with_camera_masks(
    original: &str,
    cameras: &[(&str, &[[u32; 4]])],
) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = original.parse().map_err(|e| format!("{e}"))?;
    let tables = doc
        .get_mut("cameras")
        .and_then(toml_edit::Item::as_array_of_tables_mut)
        .ok_or("`cameras` is not written as [[cameras]] tables: add the masks by hand")?;
    for &(camera, masks) in cameras {
        let table = tables
            .iter_mut()
            .find(|t| t.get("name").and_then(toml_edit::Item::as_str) == Some(camera))
            .ok_or_else(|| format!("no [[cameras]] table is named `{camera}`"))?;
        if masks.is_empty() {
            table.remove("masks");
            continue;
        }
        let mut list = toml_edit::Array::new();
        for r in masks {
            let mut a = toml_edit::Array::new();
            for &v in r {
                a.push(i64::from(v));
            }
            a.decor_mut().set_prefix("\n    ");
            list.push_formatted(toml_edit::Value::Array(a));
        }
        list.set_trailing("\n");
        list.set_trailing_comma(true);
        table.insert("masks", toml_edit::value(list));
    }
    Ok(doc.to_string())
}

/// Sets one camera's masks in the rig file `path` (replacing the ones it had; none
/// removes them); see [`replace`].
pub fn save_camera_masks(path: &Path, camera: &str, masks: &[[u32; 4]]) -> Result<(), String> {
    let original = ocellus_files::read_bounded(path, ocellus_files::MAX_CONFIG_BYTES)
        .map_err(|e| e.to_string())?;
    let text = with_camera_masks(&original, &[(camera, masks)])?;
    replace(path, &original, &text)
}

/// Replaces the rig file `path`, which held `original`, with `text`, which must load as
/// a rig: atomically, where the file really is (a symlinked rig is updated, not replaced
/// by a copy), keeping its mode; refused if the file changed since it was read.
pub fn replace(path: &Path, original: &str, text: &str) -> Result<(), String> {
    Rig::from_toml_str(text, path).map_err(|e| e.to_string())?;
    let target = std::fs::canonicalize(path).map_err(|e| e.to_string())?;
    if !std::fs::metadata(&target).is_ok_and(|m| m.is_file()) {
        return Err("not a regular file".into());
    }
    let now = ocellus_files::read_bounded(&target, ocellus_files::MAX_CONFIG_BYTES)
        .map_err(|e| e.to_string())?;
    if now != original {
        return Err("the file changed since it was read; nothing was written (try again)".into());
    }
    let mode = std::fs::metadata(&target)
        .map(|m| std::os::unix::fs::PermissionsExt::mode(&m.permissions()) & 0o7777)
        .map_err(|e| e.to_string())?;
    ocellus_files::write(&target, text.as_bytes(), ocellus_files::Replace::Yes)
        .map_err(|e| e.to_string())?;
    std::fs::set_permissions(&target, std::os::unix::fs::PermissionsExt::from_mode(mode))
        .map_err(|e| e.to_string())
}
