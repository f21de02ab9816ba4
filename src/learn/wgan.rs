//! The losses of eq. (6): WGAN with gradient penalty, plus β·E‖φ(G(z, c); τ)‖².

use candle_core::{Tensor, Var};

use super::nets::FactorNets;

/// Checks on a one-weight example that a gradient of a gradient reaches the parameter on this
/// thread: d/dw (d/dx (w·x)²)... here penalty(w) = (|w| − 1)², whose derivative at w = 3 is 4.
pub fn second_order_works() -> candle_core::Result<bool> {
    let dev = candle_core::Device::Cpu;
    let w = Var::new(&[3.0f32], &dev)?;
    let x = Var::new(&[0.5f32], &dev)?;
    let y = (w.as_tensor() * x.as_tensor())?.sum_all()?;
    let gx = y.backward()?.get(x.as_tensor()).cloned();
    let Some(gx) = gx else { return Ok(false) };
    let penalty = (gx.abs()? - 1.0)?.sqr()?.sum_all()?;
    let gw = penalty.backward()?.get(w.as_tensor()).cloned();
    Ok(match gw {
        Some(g) => (g.sum_all()?.to_scalar::<f32>()? - 4.0).abs() < 1e-4,
        None => false,
    })
}

/// The critic's loss parts for one batch (the critic minimizes `total`).
pub struct CriticLoss {
    /// E D(fake) − E D(real) + λ·penalty.
    pub total: Tensor,
    /// E D(real) − E D(fake): the critic's estimate of the Wasserstein distance.
    pub wasserstein: Tensor,
    pub penalty: Tensor,
}

/// E (‖∇ₓ D(x̂, c)‖ − 1)², differentiable with respect to the critic's parameters.
///
/// The inner gradient is taken by a first `backward` with x̂ as a variable; candle records
/// that backward pass as tensor ops, so a second `backward` of the penalty reaches the
/// parameters. This is exact only for piecewise-linear activations (see the FD test).
pub fn gradient_penalty(
    nets: &FactorNets,
    x_hat: &Tensor,
    given: &Tensor,
    emb: Option<&Tensor>,
) -> candle_core::Result<Tensor> {
    let x_hat = Var::from_tensor(&x_hat.detach())?;
    let d = nets.score(x_hat.as_tensor(), given, emb)?;
    let grads = d.sum_all()?.backward()?;
    let g = grads
        .get(x_hat.as_tensor())
        .cloned()
        .ok_or_else(|| candle_core::Error::Msg("critic does not depend on its input".into()))?;
    let norm = (g.sqr()?.sum(1)? + 1e-12)?.sqrt()?;
    (norm - 1.0)?.sqr()?.mean_all()
}

/// The critic's loss; `fake` must be detached from the generator, `mix` holds one
/// interpolation weight in [0, 1] per row ([B, 1]).
pub fn critic_loss(
    nets: &FactorNets,
    real: &Tensor,
    fake: &Tensor,
    given: &Tensor,
    emb: Option<&Tensor>,
    mix: &Tensor,
    lambda: f64,
) -> candle_core::Result<CriticLoss> {
    let d_real = nets.score(real, given, emb)?.mean_all()?;
    let d_fake = nets.score(fake, given, emb)?.mean_all()?;
    let x_hat = (real.broadcast_mul(mix)? + fake.broadcast_mul(&(1.0 - mix)?)?)?;
    // ∇ₓD depends on the embedding only through the ReLU kinks, whose derivative is zero:
    // detaching it is exact and keeps the encoder out of the second-order graph.
    let emb_const = emb.map(|e| e.detach());
    let penalty = gradient_penalty(nets, &x_hat, given, emb_const.as_ref())?;
    let wasserstein = (&d_real - &d_fake)?;
    let total = ((&d_fake - &d_real)? + (&penalty * lambda)?)?;
    Ok(CriticLoss {
        total,
        wasserstein,
        penalty,
    })
}

/// Mean squared violation E‖φ‖² of a [B, rows] violation tensor (inequalities relu'd).
pub fn analytic_term(violation: &Tensor) -> candle_core::Result<Tensor> {
    violation.sqr()?.sum(1)?.mean_all()
}

/// The generator's loss −E D(fake) + β·analytic.
pub fn generator_loss(
    nets: &FactorNets,
    fake: &Tensor,
    given: &Tensor,
    emb: Option<&Tensor>,
    analytic: Option<&Tensor>,
    beta: f64,
) -> candle_core::Result<Tensor> {
    let adv = nets.score(fake, given, emb)?.mean_all()?.neg()?;
    match analytic {
        Some(a) if beta > 0.0 => adv + (a * beta)?,
        _ => Ok(adv),
    }
}

/// The mode-covering term: `fakes` holds `blocks` generated samples for each row of `real`
/// ([blocks·B, d], block j at rows j·B ..), and the term is the mean over rows of the squared
/// distance to the nearest of that row's samples. Only the nearest sample gets a gradient
/// (winner takes all), so the other samples stay free to cover other solutions.
pub fn cover_term(real: &Tensor, fakes: &Tensor, blocks: usize) -> candle_core::Result<Tensor> {
    let (b, d) = real.dims2()?;
    let fakes = fakes.reshape((blocks, b, d))?;
    let dist = fakes.broadcast_sub(&real.unsqueeze(0)?)?.sqr()?.sum(2)?; // [blocks, B]
    let nearest = dist.detach().argmin_keepdim(0)?; // [1, B]
    dist.gather(&nearest, 0)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::config::TrainConfig;
    use crate::learn::nets::build_test_nets;
    use crate::learn::spec::{FactorSpec, Slot};
    use candle_core::{DType, Device};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn small_factor() -> FactorSpec {
        let slot = |n: &str, o, d| Slot {
            name: n.into(),
            offset: o,
            dim: d,
            kind: crate::learn::spec::SlotKind::Vector,
        };
        FactorSpec {
            name: "a|b".into(),
            outputs: vec![slot("a", 2, 3)],
            given: vec![slot("b", 0, 2)],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: vec![],
        }
    }

    /// Adam (the WGAN-GP paper's moments) over the variables whose names start with `prefix`.
    fn adam_over(varmap: &candle_nn::VarMap, prefix: &str, lr: f64) -> candle_nn::AdamW {
        use candle_nn::Optimizer;
        let vars: Vec<Var> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, v)| v.clone())
            .collect();
        assert!(!vars.is_empty(), "no variables under `{prefix}`");
        candle_nn::AdamW::new(
            vars,
            candle_nn::ParamsAdamW {
                lr,
                beta1: 0.5,
                beta2: 0.9,
                eps: 1e-8,
                weight_decay: 0.0,
            },
        )
        .unwrap()
    }

    fn rand_tensor(rng: &mut ChaCha8Rng, shape: (usize, usize), dev: &Device) -> Tensor {
        let v: Vec<f64> = (0..shape.0 * shape.1)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        Tensor::from_vec(v, shape, dev).unwrap()
    }

    /// The penalty's gradient with respect to every critic parameter agrees with central
    /// finite differences (f64, leaky ReLU critic).
    #[test]
    fn second_order_check_passes_with_the_switch() {
        assert!(second_order_works().unwrap());
    }

    #[test]
    fn penalty_parameter_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let c = TrainConfig {
            hidden: vec![6, 5],
            noise_dim: 2,
            ..TrainConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (varmap, nets) = build_test_nets(&small_factor(), &c, &mut rng, DType::F64);
        // The critic's last layer starts at zero; check at a generic point instead.
        for (k, v) in varmap.data().lock().unwrap().iter() {
            if k.starts_with("critic.mlp.l2.weight") {
                let r = rand_tensor(&mut rng, (1, 5), &dev);
                v.set(&r).unwrap();
            }
        }
        let x = rand_tensor(&mut rng, (4, 3), &dev);
        let given = rand_tensor(&mut rng, (4, 2), &dev);
        let fake = rand_tensor(&mut rng, (4, 3), &dev);
        let mix = Tensor::from_vec(vec![0.2f64, 0.5, 0.7, 0.9], (4, 1), &dev).unwrap();
        for total in [false, true] {
            // The penalty alone, then the whole critic loss.
            let penalty = || match total {
                true => {
                    critic_loss(&nets, &x, &fake, &given, None, &mix, 10.0)
                        .unwrap()
                        .total
                }
                false => gradient_penalty(&nets, &x, &given, None).unwrap(),
            };
            let grads = penalty().backward().unwrap();

            let vars: Vec<(String, Var)> = varmap
                .data()
                .lock()
                .unwrap()
                .iter()
                .filter(|(k, _)| k.starts_with("critic."))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            assert_eq!(vars.len(), 6);
            let h = 1e-6;
            let mut checked = 0;
            let mut nonzero = 0;
            for (name, var) in vars {
                let base = var
                    .as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f64>()
                    .unwrap();
                // Biases only move the ReLU kinks, so the penalty may not depend on them at all.
                let analytic = match grads.get(var.as_tensor()) {
                    Some(g) => g.flatten_all().unwrap().to_vec1::<f64>().unwrap(),
                    None => vec![0.0; base.len()],
                };
                for i in 0..base.len() {
                    let at = |delta: f64| {
                        let mut v = base.clone();
                        v[i] += delta;
                        var.set(&Tensor::from_vec(v, var.shape(), &dev).unwrap())
                            .unwrap();
                        penalty().to_scalar::<f64>().unwrap()
                    };
                    let fd = (at(h) - at(-h)) / (2.0 * h);
                    var.set(&Tensor::from_vec(base.clone(), var.shape(), &dev).unwrap())
                        .unwrap();
                    let err = (fd - analytic[i]).abs();
                    assert!(
                        err <= 1e-6 * (1.0 + fd.abs()),
                        "{name}[{i}]: analytic {} vs finite difference {fd}",
                        analytic[i]
                    );
                    checked += 1;
                    nonzero += usize::from(fd.abs() > 1e-6);
                }
            }
            assert!(checked > 50);
            assert!(
                nonzero > checked / 4,
                "penalty gradient mostly zero: {nonzero}/{checked}"
            );
        }
    }

    #[test]
    fn penalty_is_zero_for_unit_slope_critic_and_positive_otherwise() {
        // A critic whose gradient norm is 1 everywhere has zero penalty; scaling its last
        // layer by 3 gives (3 - 1)² = 4.
        let dev = Device::Cpu;
        let c = TrainConfig {
            hidden: vec![1],
            leaky_slope: 0.0,
            ..TrainConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let f = small_factor();
        let (varmap, nets) = build_test_nets(&f, &c, &mut rng, DType::F64);
        let set = |name: &str, v: Vec<f64>, shape: (usize, usize)| {
            let data = varmap.data().lock().unwrap();
            data[name]
                .set(&Tensor::from_vec(v, shape, &dev).unwrap())
                .unwrap();
        };
        // Hidden unit = 0.6 a0 + 0.8 a1 + 10 (always positive on the test points).
        set(
            "critic.mlp.l0.weight",
            vec![0.6, 0.8, 0.0, 0.0, 0.0],
            (1, 5),
        );
        let x = Tensor::from_vec(vec![0.1f64, 0.2, 0.3, -0.4, 0.5, 0.6], (2, 3), &dev).unwrap();
        let given = Tensor::zeros((2, 2), DType::F64, &dev).unwrap();
        {
            let data = varmap.data().lock().unwrap();
            data["critic.mlp.l0.bias"]
                .set(&Tensor::new(&[10.0f64], &dev).unwrap())
                .unwrap();
        }
        set("critic.mlp.l1.weight", vec![1.0], (1, 1));
        let p = gradient_penalty(&nets, &x, &given, None).unwrap();
        assert!(p.to_scalar::<f64>().unwrap().abs() < 1e-9);
        set("critic.mlp.l1.weight", vec![3.0], (1, 1));
        let p = gradient_penalty(&nets, &x, &given, None).unwrap();
        assert!((p.to_scalar::<f64>().unwrap() - 4.0).abs() < 1e-9);
    }

    /// Trained alone, the critic's estimate approaches the Wasserstein-1 distance between
    /// two unit Gaussians in the plane whose means are 3 apart (which is 3).
    #[test]
    fn critic_estimates_the_distance_between_shifted_gaussians() {
        use candle_nn::Optimizer;
        let dev = Device::Cpu;
        let c = TrainConfig {
            hidden: vec![32, 32],
            ..TrainConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut f = small_factor();
        // Two dimensions: in one, flipping the critic's slope would cross ‖∇D‖ = 0.
        f.outputs[0].dim = 2;
        f.given.clear();
        let (varmap, nets) = build_test_nets(&f, &c, &mut rng, DType::F32);
        let mut opt = adam_over(&varmap, "critic.", 1e-3);
        let given = Tensor::zeros((256, 0), DType::F32, &dev).unwrap();
        let mut w = 0.0;
        for _ in 0..300 {
            let real = crate::learn::nets::latent(&mut rng, 256, 2, 0, &dev).unwrap();
            let shift = Tensor::new(&[[3.0f32, 0.0]], &dev).unwrap();
            let fake = crate::learn::nets::latent(&mut rng, 256, 2, 0, &dev)
                .unwrap()
                .broadcast_add(&shift)
                .unwrap();
            let mix: Vec<f32> = (0..256).map(|_| rng.random::<f32>()).collect();
            let mix = Tensor::from_vec(mix, (256, 1), &dev).unwrap();
            let loss = critic_loss(&nets, &real, &fake, &given, None, &mix, 10.0).unwrap();
            w = loss.wasserstein.to_scalar::<f32>().unwrap();
            let mut grads = loss.total.backward().unwrap();
            let ids: Vec<Var> = varmap.all_vars();
            for v in &ids {
                if let Some(g) = grads.remove(v.as_tensor()) {
                    grads.insert(v.as_tensor(), g.detach());
                }
            }
            opt.step(&grads).unwrap();
        }
        assert!((w - 3.0).abs() < 0.5, "critic estimate {w}");
    }

    #[test]
    fn cover_term_is_the_mean_distance_to_each_rows_nearest_sample_and_moves_only_it() {
        let dev = Device::Cpu;
        let real = Tensor::new(&[[0.0f32], [10.0]], &dev).unwrap();
        // two blocks: row 0 is nearest to block 0's 1 (block 1: 3), row 1 to block 1's 11
        let fakes = Var::new(&[[1.0f32], [7.0], [3.0], [11.0]], &dev).unwrap();
        let t = cover_term(&real, fakes.as_tensor(), 2).unwrap();
        assert!((t.to_scalar::<f32>().unwrap() - 1.0).abs() < 1e-6);
        let g = t.backward().unwrap();
        let g: Vec<f32> = g
            .get(fakes.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // d/df (f − r)² / B = (f − r) for the two winners, 0 for the rest
        assert_eq!(g, vec![1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn cover_term_alone_teaches_a_generator_both_of_two_modes() {
        use candle_nn::Optimizer;
        let dev = Device::Cpu;
        let c = TrainConfig {
            hidden: vec![32, 32],
            noise_dim: 2,
            noise_modes: 4,
            ..TrainConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut f = small_factor();
        f.outputs[0].dim = 1;
        f.given.clear();
        let (varmap, nets) = build_test_nets(&f, &c, &mut rng, DType::F32);
        let mut opt = adam_over(&varmap, "gen.", 3e-3);
        let (b, k) = (64, 4);
        let given = Tensor::zeros((b * k, 0), DType::F32, &dev).unwrap();
        for _ in 0..300 {
            // the data: −2 or +2 with equal odds, a little noise
            let real: Vec<f32> = (0..b)
                .map(|_| {
                    let side = if rng.random::<bool>() { 2.0 } else { -2.0 };
                    side + 0.05 * rng.random_range(-1.0f32..1.0)
                })
                .collect();
            let real = Tensor::from_vec(real, (b, 1), &dev).unwrap();
            let z = crate::learn::nets::latent_blocks(&mut rng, b, k, 2, 4, &dev).unwrap();
            let fakes = nets.generate(&z, &given, None).unwrap();
            let loss = cover_term(&real, &fakes, k).unwrap();
            opt.backward_step(&loss).unwrap();
        }
        let z = crate::learn::nets::latent(&mut rng, 400, 2, 4, &dev).unwrap();
        let none = Tensor::zeros((400, 0), DType::F32, &dev).unwrap();
        let out: Vec<f32> = nets
            .generate(&z, &none, None)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let near = |m: f32| out.iter().filter(|v| (*v - m).abs() < 0.5).count();
        let (minus, plus) = (near(-2.0), near(2.0));
        // a category that wins no row gets no gradient from this term alone and may stay
        // between the modes (in training the critic moves it): so not all 400
        assert!(
            minus > 60 && plus > 60 && minus + plus > 250,
            "samples near −2: {minus}, near +2: {plus} of 400"
        );
    }
}
