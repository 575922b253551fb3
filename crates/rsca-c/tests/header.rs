//! `bindings/c/include/rsca.h` is what cbindgen generates from this crate now: a change of the
//! C API that is not in the checked-in header fails here. `RSCA_BLESS=1` rewrites the header.

use std::path::Path;

#[test]
fn the_checked_in_header_is_current() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let header = crate_dir.join("../../bindings/c/include/rsca.h");
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml"))
        .expect("crates/rsca-c/cbindgen.toml");
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut generated);
    if std::env::var_os("RSCA_BLESS").is_some() {
        std::fs::write(&header, &generated).expect("write rsca.h");
        return;
    }
    let checked_in = std::fs::read_to_string(&header).unwrap_or_default();
    let generated = String::from_utf8_lossy(&generated);
    if checked_in != generated {
        let (line, (ours, theirs)) = checked_in
            .lines()
            .chain(std::iter::repeat(""))
            .zip(generated.lines().chain(std::iter::repeat("")))
            .enumerate()
            .find(|(_, (a, b))| a != b)
            .unwrap_or((0, ("", "")));
        panic!(
            "bindings/c/include/rsca.h is stale: run `RSCA_BLESS=1 cargo test -p rsca-c --test \
             header` and commit the header. First difference, line {}:\n  checked in: {ours}\n  \
             generated:  {theirs}",
            line + 1
        );
    }
}
