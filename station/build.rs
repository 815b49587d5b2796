//! Compiles the protobuf schemas into the station's message types; protox parses
//! the .proto files, so no system `protoc` is needed.
//!
//! - Foxglove's well-known schemas for the station's recorder, whose encoded
//!   FileDescriptorSet the recorder embeds in its MCAP files. The descriptor
//!   types come along so the recorder can list the messages of the wire schema.

const PROTO_DIR: &str = "proto";
/// The Foxglove messages the recorder writes; their imports come along.
const FOXGLOVE_FILES: [&str; 3] = [
    "foxglove/PointCloud.proto",
    "foxglove/FrameTransform.proto",
    "foxglove/SceneUpdate.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed={PROTO_DIR}");
    let schemas = protox::Compiler::new([PROTO_DIR])?
        .include_imports(true)
        .open_files(FOXGLOVE_FILES)?
        .encode_file_descriptor_set();
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("foxglove.fds"), schemas)?;

    let with_descriptor = FOXGLOVE_FILES
        .iter()
        .copied()
        .chain(["google/protobuf/descriptor.proto"]);
    let descriptors = protox::compile(with_descriptor, [PROTO_DIR])?;
    prost_build::Config::new()
        .compile_well_known_types()
        .compile_fds(descriptors)?;
    Ok(())
}
