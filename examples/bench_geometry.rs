//! Prints `stylenet::geometry::bench::bench_geometry`'s figures (until the CLI's `bench`
//! includes them): `cargo run --release --example bench_geometry`.

fn main() {
    let gpu = match stylenet::gpu::Gpu::new_blocking() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(3);
        }
    };
    println!("adapter: {}", gpu.describe());
    match stylenet::geometry::bench::bench_geometry(&gpu) {
        Ok(figures) => {
            for (name, value) in figures {
                println!("{name}: {value:.2}");
            }
        }
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
