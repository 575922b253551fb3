//! Any bytes as a checkpoint file: refused with a typed error or decoded, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rsca_daemon::checkpoint::{HEADER_LEN, MAGIC, decode};

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.ckpt");
    let _ = decode(data, path);
    // The same bytes behind a valid header (magic, version, length, checksum), so the fuzzer
    // reaches the payload decoder and the consistency checks, not only the checksum.
    let mut file = Vec::with_capacity(HEADER_LEN + data.len());
    file.extend_from_slice(&MAGIC);
    file.extend_from_slice(&rsca_daemon::checkpoint::FORMAT_VERSION.to_le_bytes());
    file.extend_from_slice(&0u32.to_le_bytes());
    file.extend_from_slice(&(data.len() as u64).to_le_bytes());
    file.extend_from_slice(&crc32(data).to_le_bytes());
    file.extend_from_slice(&0u32.to_le_bytes());
    file.extend_from_slice(data);
    if let Ok(c) = decode(&file, path) {
        // A decoded checkpoint restores or is refused, never panics.
        let _ = rsca_core_restore(c);
    }
});

fn crc32(data: &[u8]) -> u32 {
    // IEEE CRC-32, bitwise (the fuzz crate keeps its dependencies to the targets' crates).
    let mut c = !0u32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

fn rsca_core_restore(c: rsca_daemon::checkpoint::Checkpoint) -> bool {
    rsca_daemon::session::Session::resume(
        match rsca_daemon::daemon::settings_from_spec(
            &c.spec,
            &rsca_daemon::config::DaemonConfig::default(),
        ) {
            Ok(s) => s,
            Err(_) => return false,
        },
        &rsca_daemon::group::Groups::new(),
        c.state,
    )
    .is_ok()
}
