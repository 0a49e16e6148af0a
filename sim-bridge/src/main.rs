//! `sim-bridge`: a simulated Franka Panda doing peg-in-hole through `ergodicd`.

fn main() {
    eprintln!("sim-bridge: the trial runner is not built yet; see the crate's library");
}
