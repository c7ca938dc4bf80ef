//! Markdown templates with `{{name}}` placeholders (the files of `xtask/templates/`): the prose of
//! a page lives in its template, the numbers come from the runs. Filling a template fails when a
//! placeholder has no value or a value has no placeholder, so a page and its generator cannot
//! drift apart silently.

use std::collections::BTreeSet;

/// `template` with every `{{name}}` replaced by its value in `values`.
pub fn fill(template: &str, values: &[(&str, String)]) -> anyhow::Result<String> {
    let mut out = String::with_capacity(template.len());
    let mut used = BTreeSet::new();
    let mut rest = template;
    while let Some(start) = rest.find("{{") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after.find("}}").ok_or_else(|| anyhow::anyhow!("an unclosed {{{{ in the template"))?;
        let name = &after[..end];
        let (_, value) = values
            .iter()
            .find(|(key, _)| *key == name)
            .ok_or_else(|| anyhow::anyhow!("the template's {{{{{name}}}}} has no value"))?;
        out.push_str(value);
        used.insert(name);
        rest = &after[end + 2..];
    }
    out.push_str(rest);
    if let Some((unused, _)) = values.iter().find(|(key, _)| !used.contains(key)) {
        anyhow::bail!("the value {unused:?} has no {{{{{unused}}}}} in the template");
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_are_filled_and_a_missing_or_unused_one_is_an_error() {
        let page =
            fill("# {{title}}\n\n{{n}} runs, {{n}} again.\n", &[("title", "T".into()), ("n", "3".into())]);
        assert_eq!(page.unwrap(), "# T\n\n3 runs, 3 again.\n");
        let missing = fill("{{a}} and {{b}}", &[("a", "1".into())]).unwrap_err();
        assert!(missing.to_string().contains("{{b}} has no value"), "{missing}");
        let unused = fill("{{a}}", &[("a", "1".into()), ("c", "2".into())]).unwrap_err();
        assert!(unused.to_string().contains("\"c\" has no {{c}}"), "{unused}");
        assert!(fill("{{a", &[]).is_err());
    }

    /// Every template of `xtask/templates/` is valid UTF-8 with closed placeholders.
    #[test]
    fn the_templates_are_well_formed() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("templates");
        let mut seen = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
            assert_eq!(text.matches("{{").count(), text.matches("}}").count());
            seen += 1;
        }
        assert!(seen >= 5, "{seen} templates");
    }
}
