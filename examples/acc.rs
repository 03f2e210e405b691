fn main() {
    let cfg = socpilot::bench::accuracy::AccuracyConfig::default();
    let r = socpilot::bench::accuracy::run_all(&cfg);
    print!("{}", socpilot::bench::accuracy::render_table(&r));
}
