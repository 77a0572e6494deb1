//! Fuzz tests of the world-file parser on stable Rust: structured mutations of the built-in
//! world files (a value replaced by an extreme or ill-typed one, a line dropped, doubled or
//! swapped, the text cut short, a stray key) must give a world or an error naming the file,
//! never a panic. The budget is `PROPTEST_CASES` (a long run: `scripts/fuzz`).

use imsl_sim::World;
use proptest::prelude::*;

const ROOM: &str = include_str!("../../worlds/room.toml");
const TURNTABLE: &str = include_str!("../../worlds/turntable.toml");

fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Values a field may be given by mistake or malice.
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "2147483648",
    "4294967296",
    "18446744073709551615",
    "-9223372036854775808",
    "0.0",
    "-0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "\"\"",
    "\"room\"",
    "\"turntable\"",
    "true",
    "[]",
    "[0.0]",
    "[1e308, 1e308, 1e308]",
    "[nan, 0.0, 0.0]",
    "[[1, 2], [3]]",
    "{}",
    "{ x = 1 }",
    "1979-05-27",
];

#[derive(Clone, Debug)]
enum Mutation {
    /// Replace the value of the line at this fraction of the file.
    Value(f64, usize),
    /// Replace the value by a random number.
    Number(f64, f64),
    Drop(f64),
    Double(f64),
    Swap(f64, f64),
    /// Cut the text at this fraction.
    Cut(f64),
    /// Insert a line at this fraction.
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
        1 => (at, "[a-z_\\[\\]=. 0-9\"]{0,20}").prop_map(|(a, s)| Mutation::Insert(a, s)),
    ]
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        lines.push(String::new());
    }
    let pick = |f: f64, n: usize| ((n.saturating_sub(1)) as f64 * f) as usize;
    let n = lines.len();
    let set_value = |line: &mut String, value: &str| {
        if let Some((key, _)) = line.split_once('=') {
            *line = format!("{key}= {value}");
        }
    };
    match m {
        Mutation::Value(a, v) => set_value(&mut lines[pick(*a, n)], VALUES[*v]),
        Mutation::Number(a, x) => set_value(&mut lines[pick(*a, n)], &format!("{x:?}")),
        Mutation::Drop(a) => {
            lines.remove(pick(*a, n));
        }
        Mutation::Double(a) => {
            let i = pick(*a, n);
            lines.insert(i, lines[i].clone());
        }
        Mutation::Swap(a, b) => lines.swap(pick(*a, n), pick(*b, n)),
        Mutation::Cut(a) => {
            let joined = lines.join("\n");
            let mut cut = (joined.len() as f64 * a) as usize;
            while !joined.is_char_boundary(cut) {
                cut -= 1;
            }
            return joined[..cut].to_string();
        }
        Mutation::Insert(a, s) => lines.insert(pick(*a, n), s.clone()),
    }
    lines.join("\n")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(256)))]

    #[test]
    fn fuzz_mutated_world_files_load_or_fail_cleanly(
        turntable in any::<bool>(),
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let (base, name) = if turntable { (TURNTABLE, "turntable.toml") } else { (ROOM, "room.toml") };
        let mut text = base.to_string();
        for m in &mutations {
            text = apply(&text, m);
        }
        if let Err(e) = World::from_toml_named(&text, name) {
            let line = e.to_string();
            prop_assert!(line.contains(name), "{}", line);
            prop_assert!(!line.contains('\n') || line.len() < 2000, "{}", line);
        }
    }
}

#[test]
fn the_unmutated_files_load() {
    World::from_toml_named(ROOM, "room.toml").unwrap();
    World::from_toml_named(TURNTABLE, "turntable.toml").unwrap();
}

#[test]
fn a_huge_value_prints_in_exponent_form() {
    let text = ROOM.replacen("radius = ", "radius = 1e308 #", 1);
    let e = World::from_toml_named(&text, "room.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains(".radius = 1e308: expected"), "{e}");
}
