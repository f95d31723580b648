//! `wip-mocap rigs`: writes the project's own glTF rigs.

use std::path::Path;

pub(crate) fn run_rigs(out: &Path) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    for spec in wip_mocap::rig::generate::all() {
        let path = out.join(format!("{}.glb", spec.name));
        let bytes = spec.to_glb()?;
        std::fs::write(&path, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!(
            "wrote {} ({} joints, {} bytes)",
            path.display(),
            spec.bones.len(),
            bytes.len()
        );
    }
    Ok(())
}
