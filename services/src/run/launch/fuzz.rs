//! Fuzz tests of the launch-file parser on stable Rust: structured mutations of the example
//! launch files (a value replaced by an extreme or ill-typed one, a line dropped, doubled or
//! swapped, the text cut short, a stray key) give a launch plan or an error naming the file,
//! never a panic. The budget is `PROPTEST_CASES` (a long run: `scripts/fuzz`).

use super::plan::Launch;
use proptest::prelude::*;
use std::path::Path;

const EXAMPLES: [(&str, &str); 3] = [
    ("room.toml", include_str!("../../../../launch/room.toml")),
    (
        "ptu-replay.toml",
        include_str!("../../../../launch/ptu-replay.toml"),
    ),
    (
        "turntable.toml",
        include_str!("../../../../launch/turntable.toml"),
    ),
];

fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Values a key may be given by mistake.
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "65536",
    "4294967296",
    "18446744073709551615",
    "-9223372036854775808",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "0.0",
    "\"\"",
    "\"ptu:\"",
    "\"replay:\"",
    "\"grbl:/dev/x@0\"",
    "\"never\"",
    "\"fifo\"",
    "\"../../../etc/passwd\"",
    "true",
    "[]",
    "[0, 0]",
    "[1000000]",
    "[-1]",
    "{}",
    "{ policy = \"on-failure\", max_restarts = 4294967295 }",
    "{ policy = \"rr\", priority = 1000 }",
];

#[derive(Clone, Debug)]
enum Mutation {
    Value(f64, usize),
    Number(f64, f64),
    Drop(f64),
    Double(f64),
    Swap(f64, f64),
    Cut(f64),
    Insert(f64, String),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = 0.0f64..1.0;
    prop_oneof![
        4 => (at.clone(), 0..VALUES.len()).prop_map(|(a, v)| Mutation::Value(a, v)),
        2 => (at.clone(), any::<f64>()).prop_map(|(a, x)| Mutation::Number(a, x)),
        1 => at.clone().prop_map(Mutation::Drop),
        1 => at.clone().prop_map(Mutation::Double),
        1 => (at.clone(), at.clone()).prop_map(|(a, b)| Mutation::Swap(a, b)),
        1 => at.clone().prop_map(Mutation::Cut),
        1 => (at, "(\\[[a-z.]{1,12}\\]|[a-z_]{1,10} = [0-9\"a-z]{0,6})").prop_map(|(a, s)| Mutation::Insert(a, s)),
    ]
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        lines.push(String::new());
    }
    let n = lines.len();
    let pick = |f: f64| ((n - 1) as f64 * f) as usize;
    let set_value = |line: &mut String, value: &str| {
        if let Some((key, _)) = line.split_once('=') {
            *line = format!("{key}= {value}");
        }
    };
    match m {
        Mutation::Value(a, v) => set_value(&mut lines[pick(*a)], VALUES[*v]),
        Mutation::Number(a, x) => set_value(&mut lines[pick(*a)], &format!("{x:?}")),
        Mutation::Drop(a) => {
            lines.remove(pick(*a));
        }
        Mutation::Double(a) => {
            let i = pick(*a);
            lines.insert(i, lines[i].clone());
        }
        Mutation::Swap(a, b) => lines.swap(pick(*a), pick(*b)),
        Mutation::Cut(a) => {
            let joined = lines.join("\n");
            let mut cut = (joined.len() as f64 * a) as usize;
            while !joined.is_char_boundary(cut) {
                cut -= 1;
            }
            return joined[..cut].to_string();
        }
        Mutation::Insert(a, s) => lines.insert(pick(*a), s.clone()),
    }
    lines.join("\n")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(256)))]

    #[test]
    fn fuzz_mutated_launch_files_plan_or_fail_cleanly(
        example in 0usize..EXAMPLES.len(),
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let (name, base) = EXAMPLES[example];
        let mut text = base.to_string();
        for m in &mutations {
            text = apply(&text, m);
        }
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch");
        if let Err(e) = Launch::parse(&text, name, &dir) {
            let line = e.to_string();
            prop_assert!(line.contains(name), "{}", line);
        }
    }
}
