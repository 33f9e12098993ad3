//! Inputs the fuzzers (fuzz/, `fuzz/run.sh`) found crashing the loader, kept as regression
//! tests: each must load or fail with a message, never panic.

use stylenet::io::{self, FileSet};

#[test]
fn fuzz_crashers_give_errors_not_panics() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_crashes");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).expect("tests/fuzz_crashes exists") {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let mut files = FileSet::new();
        files.insert(&name, std::fs::read(&path).unwrap());
        let result = std::panic::catch_unwind(|| io::load(&files, &name).map(|m| m.mesh.triangle_count()));
        match result {
            Err(_) => panic!("{name}: the loader panicked"),
            Ok(Ok(_)) => {}
            Ok(Err(e)) => {
                assert_eq!(e.file, name);
                assert!(!e.problem.is_empty());
                eprintln!("{name}: {}", e.problem);
            }
        }
        count += 1;
    }
    assert!(count >= 1);
}
