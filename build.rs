//! Compiles proto/fisheyedet/v1/detector.proto and proto/inference/grpc_predict_v2.proto (the
//! Open Inference Protocol) with protox (pure Rust: no system protoc) and
//! generates the tonic service and prost messages; the descriptor set is kept for gRPC
//! server reflection.

use protox::prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = [
        "proto/fisheyedet/v1/detector.proto",
        "proto/inference/grpc_predict_v2.proto",
    ];
    for p in protos {
        println!("cargo:rerun-if-changed={p}");
    }
    let fds = protox::compile(protos, ["proto"])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("fisheyedet_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        // Frames are counted on the wire before decoding, and images decode as slices of the
        // received buffer (src/server/grpc/codec.rs).
        .codec_path("crate::server::grpc::codec::BoundedCodec")
        .bytes(".fisheyedet.v1.Frame.image")
        .bytes(".fisheyedet.v1.DetectRequest.image")
        .bytes(".fisheyedet.v1.RawImage.data")
        .bytes(".inference.ModelInferRequest.raw_input_contents")
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
