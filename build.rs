//! Compiles the service API (`proto/panodepth/v1/depth.proto`) with protox — a pure-Rust protobuf
//! compiler, since no `protoc` exists on these machines — into prost messages and tonic
//! client/server code, and writes the encoded `FileDescriptorSet` that server reflection serves
//! (so `grpcurl` works without the `.proto`).

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/panodepth/v1/depth.proto");
    let descriptors = protox::compile(["panodepth/v1/depth.proto"], ["proto"])?;
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("panodepth_descriptor.bin"), descriptors.encode_to_vec())?;
    tonic_prost_build::configure()
        // Image and tensor payloads as `bytes::Bytes`: decoded from the request buffer without a copy.
        .bytes(".panodepth.v1")
        // Messages are encoded into a buffer reserved at their size (see `src/server/codec.rs`).
        .codec_path("crate::server::codec::SizedCodec")
        .compile_fds(descriptors)?;
    Ok(())
}
