//! Compiles the gRPC protos without a system protoc (protox), and keeps the file descriptor
//! set for server reflection.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "../../proto/motionglot/v1/motionglot.proto";
    println!("cargo:rerun-if-changed={proto}");
    let descriptors = protox::compile([proto], ["../../proto"])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("motionglot_descriptor.bin"),
        prost::Message::encode_to_vec(&descriptors),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(descriptors)?;
    Ok(())
}
