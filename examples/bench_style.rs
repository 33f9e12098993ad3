//! Prints `texture::bench::bench_style` figures until the CLI's bench calls it:
//! `cargo run --release --example bench_style` (weights from tools/weights.sh).

fn main() {
    let gpu = match stylenet::gpu::Gpu::new_blocking() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(3);
        }
    };
    println!("device: {}", gpu.describe());
    match stylenet::texture::bench::bench_style(&gpu) {
        Ok(figures) => {
            for (name, value) in figures {
                println!("{value:>10.2}  {name}");
            }
        }
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
