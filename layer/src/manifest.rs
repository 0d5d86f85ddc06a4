//! The implicit layer manifest (`manifests/XR_APILAYER_XRFUSION_fusion.json.in`), rendered with
//! the library's path. `xrfusion install` writes it; tests write it into their temp XDG dirs.

/// The template, with `@LIBRARY_PATH@` where the library's path goes.
pub const TEMPLATE: &str = include_str!("../../manifests/XR_APILAYER_XRFUSION_fusion.json.in");

/// The manifest's file name.
pub const FILE_NAME: &str = "XR_APILAYER_XRFUSION_fusion.json";

/// The built library's file name.
pub const LIBRARY_FILE: &str = "libxrfusion_layer.so";

/// The manifest text pointing at `library_path` (escaped as a JSON string).
pub fn render(library_path: &str) -> String {
    let mut esc = String::with_capacity(library_path.len());
    for c in library_path.chars() {
        match c {
            '"' => esc.push_str("\\\""),
            '\\' => esc.push_str("\\\\"),
            c if (c as u32) < 0x20 => esc.push_str(&format!("\\u{:04x}", c as u32)),
            c => esc.push(c),
        }
    }
    TEMPLATE.replace("@LIBRARY_PATH@", &esc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ext::Ext;

    #[test]
    fn template_matches_the_code() {
        let m = render("/x/libxrfusion_layer.so");
        assert!(m.contains(&format!("\"name\": \"{}\"", crate::LAYER_NAME)));
        assert!(m.contains(&format!("\"disable_environment\": \"{}\"", crate::DISABLE_ENV)));
        // Strings, not numbers: loader 1.0.20 ignores the layer otherwise (platform.md 1.4).
        assert!(m.contains("\"file_format_version\": \"1.0.0\""));
        assert!(m.contains("\"api_version\": \"1.0\""));
        assert!(m.contains("\"implementation_version\": \"1\""));
        for e in Ext::ALL {
            let entry = format!(
                "{{ \"name\": \"{}\", \"extension_version\": \"{}\" }}",
                e.name(),
                e.version()
            );
            assert!(m.contains(&entry), "{entry}");
        }
        assert!(m.contains("\"library_path\": \"/x/libxrfusion_layer.so\""));
        assert!(!m.contains('@'));
    }

    #[test]
    fn paths_are_json_escaped() {
        let m = render(r#"C:\a "b"\libxrfusion_layer.so"#);
        assert!(m.contains(r#""library_path": "C:\\a \"b\"\\libxrfusion_layer.so""#));
    }
}
