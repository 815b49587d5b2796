//! Compiles the protobuf schemas with protox, so building needs no system `protoc`,
//! and keeps the encoded FileDescriptorSet of the wire schema, which recorders
//! embed so any reader decodes the recorded messages, and the flight log's, which
//! the edge's recorder embeds and the station's plots read.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let descriptors = protox::compile(["fri.proto", "wire.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    // The flight log names the wire's event kinds; its readers decode it whole.
    let flight_log = protox::Compiler::new(["proto"])?
        .include_imports(true)
        .open_files(["flight_log.proto"])?
        .encode_file_descriptor_set();
    std::fs::write(out_dir()?.join("flight_log.fds"), flight_log)?;
    let only_log = protox::Compiler::new(["proto"])?
        .include_imports(false)
        .open_files(["flight_log.proto"])?
        .file_descriptor_set();
    prost_build::Config::new()
        .extern_path(".debris.wire", "crate::wire")
        .compile_fds(only_log)?;
    let wire = protox::Compiler::new(["proto"])?
        .include_imports(true)
        .open_files(["wire.proto"])?
        .encode_file_descriptor_set();
    std::fs::write(out_dir()?.join("wire.fds"), wire)?;
    Ok(())
}

fn out_dir() -> Result<std::path::PathBuf, std::env::VarError> {
    std::env::var("OUT_DIR").map(std::path::PathBuf::from)
}
