//! Build script: with the `python` feature, link the embedded interpreter's libpython with an
//! rpath, so `psc` loads the libpython of the interpreter it was built against (`PYO3_PYTHON`)
//! and not another one with the same soname from the system lib dir.

fn main() {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_some() {
        pyo3_build_config::add_libpython_rpath_link_args();
    }
}
