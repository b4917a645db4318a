//! Embeds libtorch's directory as an rpath so `askact` and its tests run without
//! `LD_LIBRARY_PATH`. torch-sys exports the directory as `DEP_TCH_LIBTORCH_LIB`.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    match std::env::var("DEP_TCH_LIBTORCH_LIB") {
        Ok(dir) => {
            let lib = std::path::Path::new(&dir);
            if !lib.join("libtorch_cpu.so").exists() {
                panic!(
                    "libtorch at {dir} has no libtorch_cpu.so: LIBTORCH points at the wrong folder. \
                     Unset LIBTORCH to use the repository's .libtorch/torch, or run `make setup`."
                );
            }
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        }
        Err(_) => panic!(
            "torch-sys did not report its libtorch directory; run `make setup` \
             (it installs libtorch 2.15.0 into .libtorch/)"
        ),
    }
}
