//! Test support: files (or marked parts of files) generated from a registry, which a test checks
//! and `PSC_BLESS=1` rewrites (docs/contributing.md "Generated files").

use std::path::PathBuf;

/// A path of the repository, from its root.
pub fn repo_file(rel: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// Check that the file `rel` (the part between the `markers` `(begin, end)` where given) is `want`;
/// with `PSC_BLESS` set, write `want` there instead. A difference fails naming `what` the part is,
/// its `source` and the cargo test `filter` that regenerates it.
pub fn check_generated(
    rel: &str,
    markers: Option<(&str, &str)>,
    want: &str,
    what: &str,
    source: &str,
    filter: &str,
) {
    let path = repo_file(rel);
    let text = crate::files::read_to_string(&path).unwrap_or_else(|e| panic!("{rel}: {e}"));
    let (have, whole) = match markers {
        None => (text.as_str(), want.to_string()),
        Some((begin, end)) => {
            let (head, rest) =
                text.split_once(begin).unwrap_or_else(|| panic!("{rel} lacks its begin marker"));
            let (part, tail) =
                rest.split_once(end).unwrap_or_else(|| panic!("{rel} lacks its end marker"));
            (part, format!("{head}{begin}{want}{end}{tail}"))
        }
    };
    if have == want {
        return;
    }
    if std::env::var_os("PSC_BLESS").is_some() {
        std::fs::write(&path, whole).unwrap_or_else(|e| panic!("{rel}: {e}"));
    } else {
        panic!(
            "{rel}'s {what} differs from {source}; regenerate it with \
             `PSC_BLESS=1 cargo test --locked --all-features {filter}`"
        );
    }
}
