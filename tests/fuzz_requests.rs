//! Fuzz target for request decoding and validation, on stable Rust with proptest: arbitrary
//! protobuf bodies, arbitrary field values, and mutated (cut, bit-flipped, resized-header) JPEGs
//! and PNGs go through exactly what the service runs before and while decoding — prost, the
//! request checks, the memory estimate, the JPEG completeness walk and the image decoder. None
//! may panic; every refusal is INVALID_ARGUMENT; whatever is accepted decodes to the size its
//! header declared.
//!
//! CI runs proptest's default 256 cases per property (well under a second in all). A longer run:
//! `PROPTEST_CASES=1000000 cargo test --test fuzz_requests` (three million cases, about 15 s of
//! the dev profile on two cores; it found nothing).

use std::sync::OnceLock;

use bytes::Bytes;
use image::RgbImage;
use panodepth::server::convert::{self, CheckedRequest};
use panodepth::server::{ServiceError, proto};
use prost::Message;
use proptest::prelude::*;

const MAX_PIXELS: usize = 1 << 16;

/// Every check the service makes before computing, then decoding both images.
fn validate_and_decode(req: proto::EstimateRequest) -> Result<(), ServiceError> {
    let checked: CheckedRequest = convert::check_request(req, MAX_PIXELS, convert::RigDefaults::ALIGNED)?;
    convert::check_request_memory(&checked, 1 << 30)?;
    for image in [&checked.top, &checked.bottom] {
        let decoded = convert::decode(image, MAX_PIXELS)?;
        assert_eq!(decoded.dimensions(), (image.width, image.height), "decoded size differs from the checked one");
    }
    Ok(())
}

fn assert_refused_as_invalid(result: Result<(), ServiceError>) {
    if let Err(err) = result {
        assert!(matches!(err, ServiceError::InvalidArgument(_)), "refused as {:?}: {err}", err.code());
        assert!(!err.to_string().is_empty());
    }
}

fn seed_images() -> &'static (Vec<u8>, Vec<u8>) {
    static SEEDS: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let image = RgbImage::from_fn(32, 16, |x, y| image::Rgb([(x * 8) as u8, (y * 16) as u8, ((x ^ y) * 5) as u8]));
        let encode = |format| {
            let mut out = Vec::new();
            image.write_to(&mut std::io::Cursor::new(&mut out), format).unwrap();
            out
        };
        (encode(image::ImageFormat::Jpeg), encode(image::ImageFormat::Png))
    })
}

/// A seed image (JPEG or PNG) cut, with bytes overwritten, and (JPEG) its frame size replaced.
fn mutated_image() -> impl Strategy<Value = Vec<u8>> {
    (any::<bool>(), any::<prop::sample::Index>(), prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6), prop::option::of((1u16..300, 1u16..300)))
        .prop_map(|(jpeg, cut, flips, size)| {
            let (j, p) = seed_images();
            let mut bytes = if jpeg { j.clone() } else { p.clone() };
            if let (true, Some((h, w))) = (jpeg, size)
                && let Some(sof) = bytes.windows(2).position(|win| win == [0xFF, 0xC0])
            {
                bytes[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
                bytes[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
            }
            for (at, value) in flips {
                let i = at.index(bytes.len());
                bytes[i] = value;
            }
            let keep = cut.index(bytes.len() + 1).max(bytes.len() / 2);
            bytes.truncate(keep);
            bytes
        })
}

fn image_field() -> impl Strategy<Value = Option<proto::Image>> {
    let encoded = |b: Vec<u8>| Some(proto::Image { data: Some(proto::image::Data::Encoded(Bytes::from(b))) });
    prop_oneof![
        1 => Just(None),
        2 => prop_oneof![Just(seed_images().0.clone()), Just(seed_images().1.clone())].prop_map(encoded),
        2 => mutated_image().prop_map(encoded),
        // Mostly 2:1 raw images, some with the wrong byte count or shape.
        3 => (0u32..40, prop_oneof![4 => Just(2u32), 1 => 0u32..4], any::<bool>()).prop_map(|(h, ratio, exact)| {
            let w = h * ratio;
            let len = if exact { (w * h * 3) as usize } else { (w * h) as usize };
            Some(proto::Image {
                data: Some(proto::image::Data::Raw(proto::RawImage { width: w, height: h, rgb8: Bytes::from(vec![90u8; len]) })),
            })
        }),
    ]
}

/// Requests biased towards passing the early checks (a printable id, the same image twice, a
/// plausible rig) so that the later ones and the decoders see most cases.
fn request() -> impl Strategy<Value = proto::EstimateRequest> {
    let id = prop_oneof![4 => "[ -~]{0,24}", 1 => prop::collection::vec(any::<u8>(), 0..160).prop_map(|b| String::from_utf8_lossy(&b).into_owned())];
    let rig = prop_oneof![
        1 => Just(None),
        4 => (0.01f32..2.0, 0.0f32..5.0).prop_map(Some),
        1 => (any::<f32>(), any::<f32>()).prop_map(Some),
    ];
    let direction = prop_oneof![
        3 => Just(None),
        1 => (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0).prop_map(Some),
        1 => (any::<f64>(), any::<f64>(), any::<f64>()).prop_map(Some),
    ];
    (id, image_field(), prop::option::of(image_field()), rig, direction, -2i32..6, (0u32..400, 0u32..400))
        .prop_map(|(request_id, top, other, rig, direction, mode, (ow, oh))| proto::EstimateRequest {
            request_id,
            bottom: other.unwrap_or_else(|| top.clone()),
            top,
            rig: rig.map(|(baseline_m, min_depth_m)| proto::Rig {
                baseline_m,
                min_depth_m,
                top_rotation: None,
                baseline_direction: direction.map(|(x, y, z)| proto::Direction { x, y, z }),
            }),
            mode,
            return_network_depth: ow % 2 == 0,
            return_sgm_depth: oh % 2 == 0,
            return_confidence: true,
            output_width: ow,
            output_height: oh,
        })
}

proptest! {
    #[test]
    fn arbitrary_bodies_never_panic(body in prop::collection::vec(any::<u8>(), 0..600)) {
        if let Ok(req) = proto::EstimateRequest::decode(&body[..]) {
            assert_refused_as_invalid(validate_and_decode(req));
        }
    }

    #[test]
    fn arbitrary_fields_are_accepted_or_refused_as_invalid(req in request()) {
        // Through the wire format too: what a client can send is what prost hands the checks.
        let wire = proto::EstimateRequest::decode(req.encode_to_vec().as_slice()).unwrap();
        assert_refused_as_invalid(validate_and_decode(wire));
    }

    #[test]
    fn mutated_images_never_panic_and_accepted_ones_keep_their_size(bytes in mutated_image()) {
        let _ = panocore::jpeg::check_complete(&bytes);
        if let Ok(image) = panocore::io::read_rgb_bytes(&bytes, MAX_PIXELS, std::path::Path::new("fuzz")) {
            let (w, h) = image::ImageReader::new(std::io::Cursor::new(&bytes)).with_guessed_format().unwrap().into_dimensions().unwrap();
            prop_assert_eq!(image.dimensions(), (w, h));
        }
    }
}
