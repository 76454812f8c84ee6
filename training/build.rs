//! Compiles the vendored `proto/onnx.proto` (from the PyPI `onnx` package) into Rust types with
//! protox (a pure-Rust protobuf compiler: no `protoc` is needed) and prost-build.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/onnx.proto");
    let descriptors = protox::compile(["onnx.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    Ok(())
}
