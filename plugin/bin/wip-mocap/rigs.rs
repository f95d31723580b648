//! `wip-mocap rigs`: writes the project's own glTF rigs (and, with `--conventions`, the humanoid named as
//! other tools name their rigs).

use std::path::Path;
use wip_mocap::rig::conventions::Convention;

pub(crate) fn run_rigs(out: &Path, conventions: bool) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut files: Vec<(String, usize, Vec<u8>)> = Vec::new();
    for spec in wip_mocap::rig::generate::all() {
        files.push((spec.name.to_string(), spec.bones.len(), spec.to_glb()?));
    }
    if conventions {
        for c in Convention::ALL {
            files.push((c.rig_name().to_string(), c.spec().bones.len(), c.to_glb()?));
        }
    }
    for (name, joints, bytes) in files {
        let path = out.join(format!("{name}.glb"));
        std::fs::write(&path, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!(
            "wrote {} ({joints} joints, {} bytes)",
            path.display(),
            bytes.len()
        );
    }
    Ok(())
}
