//! Unit tests of the network: shapes, output bounds, parameter count against the analytic
//! counter, weight round trip, input checks, and the upsampling against a reference bilinear.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use super::decoder::upsample2;
use super::{ModelError, NUM_SCALES, PadeNet, PadeNetConfig};


/// Deterministic pseudo-random values in [0, 1) (xorshift), independent of burn's RNG.
pub(crate) fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

fn input(dims: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
    let n = dims.iter().product();
    Tensor::from_data(TensorData::new(pseudo_random(n, seed), dims), device)
}

fn values(t: &Tensor<4>) -> Vec<f32> {
    t.to_data().try_into_vec_as::<f32>().unwrap()
}

#[test]
fn forward_shapes_are_four_scales_and_scene_features() {
    let dev = Device::flex();
    let config = PadeNetConfig::tiny();
    let net = config.init(&dev, 1).unwrap();
    let out = net.forward(input([2, 3, 32, 64], 7, &dev));
    assert_eq!(out.inverse_depth.len(), NUM_SCALES);
    for (i, (inv, pre)) in out.inverse_depth.iter().zip(&out.pre_activation).enumerate() {
        let f = 1 << (3 - i);
        assert_eq!(inv.dims(), [2, 1, 32 / f, 64 / f], "scale {i}");
        assert_eq!(pre.dims(), inv.dims());
    }
    assert_eq!(out.finest().dims(), [2, 1, 32, 64]);
    let concat = config.global_channels + config.pixel_channels + 3 * config.dilated_channels;
    assert_eq!(out.scene_features.dims(), [2, concat, 2, 4]);
}

#[test]
fn inverse_depth_is_bounded_sigmoid_of_pre_activation() {
    let dev = Device::flex();
    let net = PadeNetConfig::tiny()
        .with_max_inverse_depth_per_m(4.0)
        .init(&dev, 2)
        .unwrap();
    let out = net.forward(input([1, 3, 32, 64], 3, &dev));
    for (inv, pre) in out.inverse_depth.iter().zip(&out.pre_activation) {
        for (y, x) in values(inv).into_iter().zip(values(pre)) {
            let expected = 4.0 / (1.0 + (-x).exp());
            assert!(y > 0.0 && y < 4.0, "{y}");
            assert!((y - expected).abs() < 1e-5, "{y} vs {expected}");
        }
    }
}

#[test]
fn analytic_parameter_count_matches_burn() {
    let dev = Device::flex();
    for config in [PadeNetConfig::tiny(), PadeNetConfig::lite(), PadeNetConfig::full()] {
        let net = config.init(&dev, 3).unwrap();
        assert_eq!(net.num_params() as u64, config.cost(256, 512).params, "{config}");
    }
}

#[test]
fn lite_fits_the_cpu_budget_and_full_is_vgg16_sized() {
    let lite = PadeNetConfig::lite().cost(256, 512);
    let full = PadeNetConfig::full().cost(256, 512);
    assert!(lite.flops() < 4_000_000_000, "lite {} FLOPs", lite.flops());
    // VGG16's conv stack alone has 14.7 M parameters.
    assert!(full.params > 14_700_000, "full {} params", full.params);
    assert!(full.macs > 10 * lite.macs);
}

#[test]
fn weights_round_trip_exactly_and_mismatches_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.bpk");
    let config = PadeNetConfig::tiny();
    let a = config.init(&Device::flex(), 4).unwrap();
    a.save_weights(&path).unwrap();
    let b = config.init(&Device::flex(), 5).unwrap().load_weights(&path).unwrap();
    let x = input([1, 3, 32, 64], 9, &Device::flex());
    assert_eq!(values(&a.forward(x.clone()).pre_activation[3]), values(&b.forward(x).pre_activation[3]));

    let other = PadeNetConfig { scene_channels: 9, ..PadeNetConfig::tiny() }.init(&Device::flex(), 6).unwrap();
    let err = other.load_weights(&path).unwrap_err();
    assert!(matches!(err, ModelError::Weights { .. }), "{err}");
    let missing = config.init(&Device::flex(), 6).unwrap().load_weights(&dir.path().join("none.bpk"));
    assert!(missing.unwrap_err().to_string().contains("no such file"));
}

/// The weights a seed gives do not depend on what other threads initialise at the same time
/// (burn's random state is global; `init` draws every weight under a lock).
#[test]
fn a_seed_gives_the_same_weights_while_other_threads_initialise() {
    let config = PadeNetConfig::tiny();
    let x = input([1, 3, 32, 64], 9, &Device::flex());
    let alone = values(&config.init(&Device::flex(), 11).unwrap().forward(x.clone()).pre_activation[3]);
    let concurrent: Vec<Vec<f32>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..4)
            .map(|i| {
                let (config, x) = (config.clone(), x.clone());
                scope.spawn(move || {
                    let seed = if i % 2 == 0 { 11 } else { 12 + i };
                    (seed, values(&config.init(&Device::flex(), seed).unwrap().forward(x).pre_activation[3]))
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).filter(|(seed, _)| *seed == 11).map(|(_, v)| v).collect()
    });
    assert_eq!(concurrent.len(), 2);
    for v in concurrent {
        assert_eq!(v, alone);
    }
    let other = values(&config.init(&Device::flex(), 12).unwrap().forward(x).pre_activation[3]);
    assert_ne!(other, alone, "another seed must give other weights");
}

#[test]
fn input_checks_name_the_bad_dimension() {
    assert!(PadeNet::check_input_dims([1, 3, 256, 512]).is_ok());
    let msg = PadeNet::check_input_dims([1, 3, 250, 512]).unwrap_err().to_string();
    assert!(msg.contains("512×250") && msg.contains("16"), "{msg}");
    assert!(PadeNet::check_input_dims([1, 4, 256, 512]).unwrap_err().to_string().contains("4"));
    assert!(PadeNet::check_input_dims([0, 3, 256, 512]).is_err());
    let bad = PadeNetConfig { encoder_convs: [1, 0, 1, 1, 1], ..PadeNetConfig::tiny() };
    assert!(bad.init(&Device::flex(), 0).unwrap_err().to_string().contains("encoder_convs"));
}

/// Reference half-pixel bilinear ×2 (ONNX `Resize` linear/half_pixel, PyTorch
/// `align_corners=False`): source coordinate (i + 0.5) / 2 − 0.5, clamped to the edge.
fn reference_upsample2(src: &[f32], h: usize, w: usize) -> Vec<f32> {
    let coord = |i: usize, n: usize| {
        let x = ((i as f32 + 0.5) / 2.0 - 0.5).max(0.0);
        let i0 = (x.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, x - i0 as f32)
    };
    let mut out = vec![0.0; 4 * h * w];
    for y in 0..2 * h {
        let (y0, y1, fy) = coord(y, h);
        for x in 0..2 * w {
            let (x0, x1, fx) = coord(x, w);
            let at = |yy: usize, xx: usize| src[yy * w + xx];
            let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
            let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
            out[y * 2 * w + x] = top * (1.0 - fy) + bottom * fy;
        }
    }
    out
}

#[test]
fn upsampling_is_half_pixel_bilinear() {
    let (h, w) = (3, 5);
    let src = pseudo_random(h * w, 11);
    let x = Tensor::<4>::from_data(TensorData::new(src.clone(), [1, 1, h, w]), &Device::flex());
    let got = values(&upsample2(x));
    let expected = reference_upsample2(&src, h, w);
    for (g, e) in got.iter().zip(&expected) {
        assert!((g - e).abs() < 1e-6, "{g} vs {e}");
    }
}
