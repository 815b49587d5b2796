//! Compiles the edge's flight-log schema into the station's own message types: one
//! schema, two readers, and no dependency on the edge crate (the station owns no
//! control). protox parses the .proto, so no system `protoc` is needed.

const PROTO_DIR: &str = "../edge/proto";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed={PROTO_DIR}/flight_log.proto");
    let descriptors = protox::compile(["flight_log.proto"], [PROTO_DIR])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    Ok(())
}
