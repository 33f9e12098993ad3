use crate::mesh::Mesh;

/// Writes `mesh` as a self-contained GLB (textures embedded as PNG).
pub fn export_glb(mesh: &Mesh) -> Result<Vec<u8>, String> {
    Err(format!(
        "export not written yet ({} vertices)",
        mesh.vertex_count()
    ))
}
