//! The README's parameter reference is generated from the table; this test fails when it is
//! stale. Test-only (it reads and, on request, rewrites README.md), so it sits apart from the
//! pure table code (`tests/cli/core_purity.rs` lists it as test-only).

use super::table::reference_markdown;

/// The README's reference is generated; regenerate it with
/// `KNR_UPDATE_README=1 cargo test --release --offline --lib readme`.
#[test]
fn readme_parameter_reference_is_current() {
    const BEGIN: &str = "<!-- params:begin -->\n";
    const END: &str = "<!-- params:end -->";
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/README.md");
    let text = std::fs::read_to_string(path).unwrap();
    let start = text
        .find(BEGIN)
        .expect("README.md has no <!-- params:begin --> marker");
    let start = start + BEGIN.len();
    let end = start
        + text[start..]
            .find(END)
            .expect("README.md has no params:end marker");
    let want = reference_markdown();
    if text[start..end] == want {
        return;
    }
    if std::env::var_os("KNR_UPDATE_README").is_some() {
        let updated = format!("{}{want}{}", &text[..start], &text[end..]);
        std::fs::write(path, updated).unwrap();
        return;
    }
    panic!(
        "README.md's parameter reference differs from config::reference_markdown(); \
         regenerate it with `KNR_UPDATE_README=1 cargo test --release --offline --lib readme`"
    );
}
