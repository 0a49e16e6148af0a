//! What a real arm adds to the simulated one, each off by default: noise on the joint
//! positions the controller reads, noise on the torques it commands, and a delay before a
//! desired pose reaches the impedance law (`sim-bridge trials --encoder-noise`,
//! `--torque-noise`, `--command-delay-ms`; the heavier peg is
//! [`crate::scene::SceneConfig::peg_mass_scale`]). The noise comes from streams seeded by
//! the trial's seed and the delay runs on simulated time, so a lockstep run stays
//! reproducible bit for bit.

use std::collections::VecDeque;

use ergodic_engine::rng::Rng;

use crate::panda::JointVector;

/// How much of each the arm adds (all zero: nothing, the simulated arm as it was).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Disturbances {
    /// Standard deviation of the zero-mean Gaussian noise on each joint position read, rad.
    pub encoder_noise: f64,
    /// Each commanded joint torque is multiplied by `1 + torque_noise * N(0, 1)`.
    pub torque_noise: f64,
    /// How long a desired pose takes to reach the impedance law, ns of simulated time.
    pub command_delay_ns: u64,
}

/// Mixed into the trial's seed for the encoders' stream.
const ENCODER_STREAM: u64 = 0x656e_636f_6465_7273;
/// Mixed into the trial's seed for the torques' stream.
const TORQUE_STREAM: u64 = 0x746f_7271_7565_7321;

/// One trial's noise: a stream for the encoders and one for the torques (turning one on
/// leaves the other's draws as they were), each drawn from only while its level is not 0.
#[derive(Debug, Clone)]
pub struct Noise {
    encoder: f64,
    torque: f64,
    encoder_rng: Rng,
    torque_rng: Rng,
}

impl Noise {
    /// The noise `d` asks for, seeded by the trial's `seed`.
    pub fn new(d: &Disturbances, seed: u64) -> Self {
        Self {
            encoder: d.encoder_noise,
            torque: d.torque_noise,
            encoder_rng: Rng::new(seed ^ ENCODER_STREAM),
            torque_rng: Rng::new(seed ^ TORQUE_STREAM),
        }
    }

    /// The joint positions as the encoders read `q` (`q` itself when the noise is off).
    pub fn encoders(&mut self, q: &JointVector) -> JointVector {
        if self.encoder == 0.0 {
            return *q;
        }
        let (sd, rng) = (self.encoder, &mut self.encoder_rng);
        JointVector::from_fn(|i, _| q[i] + sd * rng.normal())
    }

    /// The torques the joints apply when `tau` is commanded (`tau` itself when off).
    pub fn torques(&mut self, tau: &JointVector) -> JointVector {
        if self.torque == 0.0 {
            return *tau;
        }
        let (f, rng) = (self.torque, &mut self.torque_rng);
        JointVector::from_fn(|i, _| tau[i] * (1.0 + f * rng.normal()))
    }
}

/// Commands on their way to the arm: each is due `delay_ns` of simulated time after it was
/// sent and comes out in the order sent (first in, first out).
#[derive(Debug, Clone)]
pub struct Delay<T> {
    delay_ns: u64,
    pending: VecDeque<(u64, T)>,
}

impl<T> Delay<T> {
    /// A line with this delay (0: each command is due when sent).
    pub fn new(delay_ns: u64) -> Self {
        Self {
            delay_ns,
            pending: VecDeque::new(),
        }
    }

    /// Sends `item` at `now_ns`.
    pub fn send(&mut self, now_ns: u64, item: T) {
        self.pending
            .push_back((now_ns.saturating_add(self.delay_ns), item));
    }

    /// The oldest command due by `now_ns`, if any (call until `None`).
    pub fn due(&mut self, now_ns: u64) -> Option<T> {
        match self.pending.front() {
            Some((at, _)) if *at <= now_ns => self.pending.pop_front().map(|(_, x)| x),
            _ => None,
        }
    }

    /// How many commands are on their way.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_delayed_command_comes_out_at_its_tick_and_in_order() {
        // 5 ms at 1 kHz: a command sent at step 10 (10 ms) is due at step 15, not before;
        // two sent at the same step come out together, first sent first.
        let ms = 1_000_000;
        let mut line = Delay::new(5 * ms);
        line.send(10 * ms, 'a');
        line.send(10 * ms, 'b');
        line.send(20 * ms, 'c');
        for step in 10..15 {
            assert_eq!(line.due(step * ms), None, "step {step}");
        }
        assert_eq!(line.due(15 * ms), Some('a'));
        assert_eq!(line.due(15 * ms), Some('b'));
        assert_eq!(line.due(15 * ms), None);
        assert_eq!(line.len(), 1);
        assert_eq!(line.due(24 * ms), None);
        // A step that comes late (a coarser clock) releases what is overdue.
        assert_eq!(line.due(30 * ms), Some('c'));
        assert!(line.is_empty());
        // No delay: due at the step it is sent.
        let mut now = Delay::new(0);
        now.send(7, 1);
        assert_eq!(now.due(7), Some(1));
    }

    #[test]
    fn the_noise_is_nothing_when_off_and_the_same_draw_for_the_same_seed() {
        let q = JointVector::from_fn(|i, _| 0.1 * i as f64 - 0.3);
        let mut off = Noise::new(&Disturbances::default(), 3);
        for _ in 0..10 {
            assert_eq!(off.encoders(&q), q);
            assert_eq!(off.torques(&q), q);
        }
        let d = Disturbances {
            encoder_noise: 1e-4,
            torque_noise: 0.01,
            command_delay_ns: 0,
        };
        let draw = |seed: u64| {
            let mut n = Noise::new(&d, seed);
            (0..100)
                .map(|_| (n.encoders(&q), n.torques(&q)))
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
        // The streams are apart: the encoders draw the same whether the torques are noisy.
        let mut alone = Noise::new(
            &Disturbances {
                torque_noise: 0.0,
                ..d
            },
            3,
        );
        let mut both = Noise::new(&d, 3);
        for _ in 0..10 {
            both.torques(&q);
            assert_eq!(alone.encoders(&q), both.encoders(&q));
        }
    }

    #[test]
    fn the_noise_has_the_asked_spread() {
        // 7000 draws of each: the sample standard deviation of a Gaussian is within
        // 3.5 / sqrt(2 n) ~ 3 % of the true one but for one time in ~4000; the mean within
        // 3.5 sd / sqrt(n) ~ 0.04 sd.
        let q = JointVector::from_element(0.5);
        let d = Disturbances {
            encoder_noise: 1e-4,
            torque_noise: 0.01,
            command_delay_ns: 0,
        };
        let mut n = Noise::new(&d, 11);
        let (mut enc, mut tau) = (Vec::new(), Vec::new());
        for _ in 0..1000 {
            enc.extend((n.encoders(&q) - q).iter().map(|e| e / 1e-4));
            tau.extend(n.torques(&q).iter().map(|t| (t / 0.5 - 1.0) / 0.01));
        }
        for (what, z) in [("encoders", &enc), ("torques", &tau)] {
            let m = z.iter().sum::<f64>() / z.len() as f64;
            let sd = (z.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (z.len() - 1) as f64).sqrt();
            assert!(m.abs() < 0.042, "{what}: mean {m}");
            assert!((sd - 1.0).abs() < 0.03, "{what}: sd {sd}");
        }
    }
}
