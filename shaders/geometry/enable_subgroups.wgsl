// Shared prefix for subgroup kernels on wasm32 only (browsers require the directive before
// any declaration; naga 30 natively rejects it, see geometry::chamfer).
enable subgroups;

