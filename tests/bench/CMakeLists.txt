# Google Benchmark programs, named bench_*; ./dev bench builds them in release and runs them all.
find_package(benchmark REQUIRED)
