//! `cargo bench --bench accuracy`: the SOC accuracy table, the same as
//! `socpilot bench accuracy`. Figures, not timings.

fn main() {
    use socpilot::bench::accuracy::{AccuracyConfig, render_table, run_all};
    let results = run_all(&AccuracyConfig::default());
    print!("{}", render_table(&results));
}
