//! Emits `cfg(host_avx2)` when the crate is built for the machine that builds it (no cross
//! compilation, so its tests run here) and that machine's CPU has AVX2. The unit tests of the
//! AVX2 kernels are `ignore`d without it, so that a run reports them as not run instead of
//! passing them unrun.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(host_avx2)");
    println!("cargo::rerun-if-changed=build.rs");
    // A build script runs on the host: its target_arch is the host's.
    #[cfg(target_arch = "x86_64")]
    {
        let native = std::env::var("TARGET").ok() == std::env::var("HOST").ok();
        if native && std::arch::is_x86_feature_detected!("avx2") {
            println!("cargo::rustc-cfg=host_avx2");
        }
    }
}
