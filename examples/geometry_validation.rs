//! The validation loss of geometry network weights files on 16 pairs the training runs never
//! drew (data seed 991, 512 loss samples, the encoder on 256; `train::validation_loss`), and of
//! the same network untrained, for docs/geometry-network.md:
//!     cargo run --release --example geometry_validation -- WEIGHTS.safetensors...
//! (no argument: the committed models/geometry-v1.safetensors).

use stylenet::geometry::network::{self, GeometryNetwork};
use stylenet::geometry::train;

fn main() -> Result<(), String> {
    let gpu = stylenet::gpu::Gpu::new_blocking().map_err(|e| e.to_string())?;
    let paths: Vec<String> = std::env::args().skip(1).collect();
    let nets: Vec<(String, GeometryNetwork)> = if paths.is_empty() {
        vec![(
            "models/geometry-v1.safetensors (compiled in)".into(),
            network::trained()?,
        )]
    } else {
        paths
            .iter()
            .map(|p| {
                let bytes = std::fs::read(p).map_err(|e| format!("{p}: {e}"))?;
                Ok((p.clone(), GeometryNetwork::from_safetensors(&bytes)?.0))
            })
            .collect::<Result<_, String>>()?
    };
    for (name, net) in nets {
        let untrained = GeometryNetwork::new(net.config, 1).map_err(|e| e.to_string())?;
        for (label, n) in [("trained", &net), ("untrained", &untrained)] {
            let r = train::validation_loss(&gpu, n, 16, 512, 256, 991).map_err(|e| e.to_string())?;
            println!(
                "{name} [{}] {label}: loss {:.3}  D_part(phi(P),Q) {:.3}  D_part(xi(P),P) {:.3}  Ch(phi(P),Q) {:.4}",
                net.config.encoder_kind(),
                r.loss,
                r.terms[0],
                r.terms[1],
                r.terms[4]
            );
        }
    }
    Ok(())
}
