//! Compiles the protobuf schemas with protox, so building needs no system `protoc`,
//! and keeps the encoded FileDescriptorSet of the wire schema, which recorders
//! embed so any reader decodes the recorded messages.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let descriptors = protox::compile(["fri.proto", "wire.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    let wire = protox::Compiler::new(["proto"])?
        .include_imports(true)
        .open_files(["wire.proto"])?
        .encode_file_descriptor_set();
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("wire.fds"), wire)?;
    Ok(())
}
