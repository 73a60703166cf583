//! The files under deploy/ (Dockerfile, compose, systemd, Slurm, Kubernetes, READMEs) call
//! `demsweep` with subcommands and flags; this checks every such call against the real
//! binary's `--help`, so a renamed or misspelled flag fails here and not on a cluster.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_demsweep");

/// One `demsweep ...` call found in a file.
#[derive(Debug, Clone)]
struct Invocation {
    file: String,
    line: usize,
    /// The words after `demsweep` (quotes removed).
    words: Vec<String>,
}

/// What `demsweep <path...> --help` says: its subcommands and its `--flags`.
struct Help {
    commands: BTreeSet<String>,
    flags: BTreeSet<String>,
}

#[derive(Default)]
struct Helps(HashMap<Vec<String>, Help>);

impl Helps {
    fn get(&mut self, path: &[String]) -> &Help {
        self.0.entry(path.to_vec()).or_insert_with(|| {
            let out = Command::new(BIN)
                .args(path)
                .arg("--help")
                .output()
                .expect("running demsweep --help");
            assert!(
                out.status.success(),
                "demsweep {} --help failed: {}",
                path.join(" "),
                String::from_utf8_lossy(&out.stderr)
            );
            parse_help(&String::from_utf8_lossy(&out.stdout))
        })
    }
}

fn parse_help(text: &str) -> Help {
    let mut commands = BTreeSet::new();
    let mut in_commands = false;
    for line in text.lines() {
        if line.trim_end() == "Commands:" {
            in_commands = true;
            continue;
        }
        if in_commands {
            if line.trim().is_empty() || !line.starts_with(' ') {
                in_commands = false;
                continue;
            }
            if let Some(name) = line.split_whitespace().next() {
                if name != "help" {
                    commands.insert(name.to_string());
                }
            }
        }
    }
    let mut flags = BTreeSet::new();
    let bytes = text.as_bytes();
    let mut i = 0;
    while let Some(p) = text[i..].find("--") {
        let start = i + p;
        let mut end = start + 2;
        while end < bytes.len() && (bytes[end].is_ascii_alphanumeric() || bytes[end] == b'-') {
            end += 1;
        }
        if end > start + 2 {
            flags.insert(text[start..end].to_string());
        }
        i = end.max(start + 2);
    }
    Help { commands, flags }
}

fn unquote(s: &str) -> String {
    s.trim()
        .trim_end_matches(',')
        .trim()
        .trim_matches(|c| c == '"' || c == '\'')
        .to_string()
}

fn is_demsweep(word: &str) -> bool {
    let w = unquote(word);
    w == "demsweep" || w.ends_with("/demsweep")
}

/// Joins shell line continuations (a line ending in `\`), keeping the first line's number.
fn logical_lines(text: &str) -> Vec<(usize, String)> {
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let (n, mut acc) = pending.take().unwrap_or((i + 1, String::new()));
        let t = line.trim_end();
        if let Some(head) = t.strip_suffix('\\') {
            acc.push_str(head);
            acc.push(' ');
            pending = Some((n, acc));
        } else {
            acc.push_str(line);
            out.push((n, acc));
        }
    }
    if let Some(p) = pending {
        out.push(p);
    }
    out
}

/// Shell-style calls: `demsweep <words>` on a (joined) line, up to the end of the command
/// (`;`, `&&`, `|`, `)`, a comment, a redirection, or a Markdown backtick).
fn shell_invocations(file: &str, text: &str) -> Vec<Invocation> {
    let mut found = Vec::new();
    for (n, line) in logical_lines(text) {
        let mut from = 0;
        while let Some(p) = line[from..].find("demsweep ") {
            let at = from + p;
            from = at + "demsweep ".len();
            let before = line[..at].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '-' || c == '.') {
                continue;
            }
            // `useradd --gid demsweep`, `sudo -u demsweep ...`: the user, a flag's value.
            let word_start = line[..at].rfind(char::is_whitespace).map_or(0, |s| s + 1);
            let prev = line[..word_start].split_whitespace().next_back();
            if prev.is_some_and(|w| w.starts_with('-') && w != "--") {
                continue;
            }
            let mut rest = &line[from..];
            if let Some(b) = rest.find('`') {
                rest = &rest[..b];
            }
            // `)`, `;` and `|` end the command unless inside a `$(...)` of its own.
            let mut words = Vec::new();
            let mut depth = 0i32;
            for w in rest.split_whitespace() {
                if depth == 0
                    && (matches!(w, "&&" | "||" | "&" | "#")
                        || w.starts_with('>')
                        || w.starts_with("2>"))
                {
                    break;
                }
                let mut cut = None;
                for (i, c) in w.char_indices() {
                    match c {
                        '(' => depth += 1,
                        ')' if depth > 0 => depth -= 1,
                        ')' | ';' | '|' if depth == 0 => {
                            cut = Some(i);
                            break;
                        }
                        _ => {}
                    }
                }
                let part = unquote(cut.map_or(w, |c| &w[..c]));
                if !part.is_empty() {
                    words.push(part);
                }
                if cut.is_some() {
                    break;
                }
            }
            if words.first().is_some_and(|w| is_demsweep(w)) {
                continue; // `sudo -u demsweep /usr/local/bin/demsweep ...`: the next match
            }
            found.push(Invocation {
                file: file.to_string(),
                line: n,
                words,
            });
        }
    }
    found
}

/// An array of strings in a file: `[...]` (Dockerfile exec form, YAML flow) or a YAML block
/// sequence under `command:` / `args:`.
struct Array {
    line: usize,
    key: String,
    items: Vec<String>,
}

fn arrays(text: &str) -> Vec<Array> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    // Flow arrays (may span lines).
    let mut i = 0;
    while let Some(p) = text[i..].find('[') {
        let open = i + p;
        let Some(q) = text[open..].find(']') else {
            break;
        };
        let close = open + q;
        let body = &text[open + 1..close];
        let items: Vec<String> = body.split(',').map(unquote).collect();
        let line_start = text[..open].rfind('\n').map_or(0, |s| s + 1);
        let key = text[line_start..open]
            .trim()
            .trim_start_matches("- ")
            .to_string();
        let line = text[..open].matches('\n').count() + 1;
        if !items.is_empty() && body.contains('"') {
            out.push(Array { line, key, items });
        }
        i = open + 1;
    }
    // Block sequences under command: / args:.
    for (n, l) in lines.iter().enumerate() {
        let t = l.trim();
        let t = t.strip_prefix("- ").unwrap_or(t);
        if t != "command:" && t != "args:" {
            continue;
        }
        let indent = l.len() - l.trim_start().len();
        let mut items = Vec::new();
        for m in &lines[n + 1..] {
            let mi = m.len() - m.trim_start().len();
            let mt = m.trim();
            match mt.strip_prefix("- ") {
                Some(item) if mi >= indent => items.push(unquote(item)),
                _ => break,
            }
        }
        if items.first().is_some_and(|f| f == "|" || f == ">") {
            continue; // a script: the shell pass reads it
        }
        if !items.is_empty() {
            out.push(Array {
                line: n + 1,
                key: t.trim_end_matches(':').to_string(),
                items,
            });
        }
    }
    out.sort_by_key(|a| a.line);
    out
}

fn array_invocations(file: &str, text: &str) -> Vec<Invocation> {
    let arrays = arrays(text);
    let mut found = Vec::new();
    for (k, a) in arrays.iter().enumerate() {
        if !a.items.first().is_some_and(|f| is_demsweep(f)) {
            continue;
        }
        let mut words: Vec<String> = a.items[1..].to_vec();
        // `command: ["demsweep"]` followed by `args: [...]`.
        if words.is_empty() && a.key.starts_with("command") {
            if let Some(next) = arrays.get(k + 1).filter(|n| n.key.starts_with("args")) {
                words = next.items.clone();
            }
        }
        found.push(Invocation {
            file: file.to_string(),
            line: a.line,
            words,
        });
    }
    found
}

fn invocations(file: &str, text: &str) -> Vec<Invocation> {
    let mut v = shell_invocations(file, text);
    v.extend(array_invocations(file, text));
    v
}

/// Checks one call: the subcommand path exists and every `--flag` is in its help. Returns
/// the subcommand path (empty for prose such as "demsweep workers need ...").
fn check(inv: &Invocation, helps: &mut Helps, errors: &mut Vec<String>) -> Vec<String> {
    let mut path: Vec<String> = Vec::new();
    let mut rest = inv.words.as_slice();
    while let Some(w) = rest.first() {
        if helps.get(&path).commands.contains(w) {
            path.push(w.clone());
            rest = &rest[1..];
        } else {
            break;
        }
    }
    let where_ = format!("{}:{}", inv.file, inv.line);
    if path.is_empty() {
        // Prose ("the demsweep server"), unless it looks like a command line.
        if rest.iter().any(|w| w.starts_with("--")) {
            errors.push(format!(
                "{where_}: `demsweep {}`: unknown subcommand",
                inv.words.join(" ")
            ));
        }
        return path;
    }
    let help = helps.get(&path);
    if !help.commands.is_empty() {
        errors.push(format!(
            "{where_}: `demsweep {}` needs a subcommand of `{}`",
            inv.words.join(" "),
            path.join(" ")
        ));
        return path;
    }
    for w in rest {
        if !w.starts_with("--") || w == "--" {
            continue;
        }
        let flag = w.split('=').next().unwrap_or(w);
        if !help.flags.contains(flag) {
            errors.push(format!(
                "{where_}: `demsweep {}`: no flag {flag} (see demsweep {} --help)",
                inv.words.join(" "),
                path.join(" ")
            ));
        }
    }
    path
}

fn deploy_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            deploy_files(&p, out);
        } else {
            out.push(p);
        }
    }
}

#[test]
fn deploy_files_use_existing_subcommands_and_flags() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    deploy_files(&root.join("deploy"), &mut files);
    files.sort();
    let mut helps = Helps::default();
    let mut errors = Vec::new();
    let mut seen: BTreeSet<(String, String)> = BTreeSet::new();
    for f in &files {
        let rel = f.strip_prefix(root).unwrap().display().to_string();
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        for inv in invocations(&rel, &text) {
            let path = check(&inv, &mut helps, &mut errors);
            if !path.is_empty() {
                seen.insert((rel.clone(), path.join(" ")));
            }
        }
    }
    assert!(errors.is_empty(), "deploy/ files:\n{}", errors.join("\n"));
    // The extraction found the calls each file is there for.
    for (file, cmd) in [
        ("deploy/Dockerfile", "serve"),
        ("deploy/compose.yaml", "serve"),
        ("deploy/compose.yaml", "worker"),
        ("deploy/compose.yaml", "token create"),
        ("deploy/systemd/demsweep-server.service", "serve"),
        ("deploy/systemd/demsweep-worker@.service", "worker"),
        ("deploy/slurm/workers.sbatch", "worker"),
        ("deploy/k8s/server.yaml", "serve"),
        ("deploy/k8s/workers.yaml", "worker"),
        ("deploy/k8s/README.md", "token create"),
        ("deploy/README.md", "token create"),
    ] {
        assert!(
            seen.contains(&(file.to_string(), cmd.to_string())),
            "no `demsweep {cmd}` found in {file}; found: {seen:?}"
        );
    }
}

/// The checker itself: misspelled flags and subcommands in each form are caught.
#[test]
fn deploy_checker_catches_misspellings() {
    let mut helps = Helps::default();
    let cases = [
        (
            "subshell in an argument",
            "exec demsweep worker --name \"$(hostname -s)\" \\\n  --idle-exitt 600\n",
            1,
        ),
        (
            "good shell",
            "exec demsweep worker \\\n    --threads 4 \\\n    --idle-exit 600\n",
            0,
        ),
        (
            "shell typo",
            "demsweep worker --threads 4 \\\n  --idle-exitt 600\n",
            1,
        ),
        ("prefix of a flag", "demsweep worker --idle-exi 600\n", 1),
        ("issue's name", "demsweep worker --exit-when-idle 600\n", 1),
        (
            "flow array",
            "CMD [\"demsweep\", \"serve\", \"--dbb\", \"/data/x.db\"]\n",
            1,
        ),
        (
            "good flow",
            "command: [\"demsweep\", \"serve\", \"--db\", \"/d\", \"--listen\", \"0.0.0.0:1\"]\n",
            0,
        ),
        (
            "block list",
            "command:\n  - demsweep\n  - worker\n  - --sever\n  - http://s\n",
            1,
        ),
        (
            "command+args",
            "command: [\"demsweep\"]\nargs: [\"worker\", \"--thread\", \"4\"]\n",
            1,
        ),
        (
            "token",
            "X=$(demsweep token create --db /d --rol work)\n",
            1,
        ),
        ("no subcommand", "demsweep serv --db x\n", 1),
        (
            "markdown",
            "run `demsweep worker --threads 2` (not --bogus)\n",
            0,
        ),
        ("prose", "the demsweep server listens on loopback\n", 0),
        (
            "user",
            "useradd --gid demsweep --home-dir /var/lib/demsweep --shell /bin/false x\n",
            0,
        ),
        (
            "sudo",
            "sudo -u demsweep /usr/local/bin/demsweep token create --db x --role work\n",
            0,
        ),
        (
            "sudo typo",
            "sudo -u demsweep /usr/local/bin/demsweep token create --dbx x\n",
            1,
        ),
    ];
    for (name, text, want) in cases {
        let mut errors = Vec::new();
        for inv in invocations(name, text) {
            check(&inv, &mut helps, &mut errors);
        }
        assert_eq!(errors.len(), want, "{name}: {errors:?}");
    }
}
