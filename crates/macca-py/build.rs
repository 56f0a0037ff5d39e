//! Gives the extension module a run path to libtorch, as torch-sys gives the
//! `macca` binary: `<checkout>/.libtorch/lib` (the link scripts/setup-libtorch.sh
//! makes), then the directory it points at (the per-user cache), so an
//! installed package keeps finding libtorch if the checkout moves.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Some(root) = std::env::var_os("LIBTORCH") else {
        return;
    };
    let lib = std::path::Path::new(&root).join("lib");
    let mut paths = vec![lib.display().to_string()];
    if let Ok(real) = std::fs::canonicalize(&lib) {
        let real = real.display().to_string();
        if !paths.contains(&real) {
            paths.push(real);
        }
    }
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,{}", paths.join(":"));
}
