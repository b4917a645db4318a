fn main() {
    let report = render::bench::run(&render::bench::BenchConfig::default()).unwrap();
    print!("{}", report.table());
}
