//! Compiles `proto/rtexpo.proto` and `proto/foxglove.proto` with `protox` (no `protoc` binary
//! needed) into Rust types (`$OUT_DIR/rtexpo.rs`, `$OUT_DIR/foxglove.rs`) and one serialized
//! `FileDescriptorSet` (`$OUT_DIR/rtexpo.fds.bin`, with the imported Google well-known types)
//! that every MCAP schema carries.

use std::{env, fs, path::PathBuf};

use prost::Message;

fn main() {
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(["rtexpo.proto", "foxglove.proto"], ["proto"])
        .unwrap_or_else(|e| panic!("compiling proto/: {e}"));

    // The schema embedded in log files does not need comments and source positions.
    let mut embedded = fds.clone();
    for file in &mut embedded.file {
        file.source_code_info = None;
    }
    let out_dir = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR is set by cargo"));
    let fds_path = out_dir.join("rtexpo.fds.bin");
    fs::write(&fds_path, embedded.encode_to_vec())
        .unwrap_or_else(|e| panic!("writing {}: {e}", fds_path.display()));

    prost_build::Config::new()
        .enable_type_names()
        .compile_fds(fds)
        .unwrap_or_else(|e| panic!("generating Rust code for proto/: {e}"));
}
