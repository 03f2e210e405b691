//! `cargo bench --bench accuracy`: the SOC accuracy table, the same as
//! `socpilot bench accuracy`. Figures, not timings.

fn main() {
    use socpilot::bench::accuracy::{AccuracyConfig, render_table, run_all};
    let cfg = AccuracyConfig::default();
    print!("{}", render_table(&run_all(&cfg), &cfg));
}
