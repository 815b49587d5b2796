//! Compiles the flight-log schema with protox (no system `protoc` needed) and keeps
//! its encoded FileDescriptorSet, which the recorder embeds as the MCAP schema so
//! Foxglove and other readers can decode the messages.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let descriptors = protox::compile(["flight_log.proto"], ["proto"])?;
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("flight_log.fds"), descriptors.encode_to_vec())?;
    prost_build::Config::new().compile_fds(descriptors)?;
    Ok(())
}
