//! A study run as shards, as docs/cluster.md runs it on a cluster: `bvhq study --shard K/N` in
//! separate processes at the same time, then `bvhq report` over the shard folders, gives the
//! rows and the report of one unsharded run with the same settings. Timing columns differ
//! between any two runs and are left out of the comparison; everything else (scenes, builders,
//! parameters, metrics, counters, build identity) must be equal, and no row may be missing.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// The settings every run shares: two small scenes (one per shard), two builders, tiny images.
const SETTINGS: [&str; 12] = [
    "--scenes",
    "zoo:scanned:1200:5,zoo:conference:1500:5",
    "--builders",
    "lbvh,sweep_sah",
    "--res",
    "20x14",
    "--rays-per-pixel",
    "2",
    "--reps",
    "1",
    "--seed",
    "3",
];

/// Columns whose values are measured times (or follow from them).
const TIMING_COLUMNS: [&str; 9] = [
    "build_seconds",
    "ns_per_ray",
    "ns_per_ray_q1",
    "ns_per_ray_q3",
    "repetitions",
    "ci_low_ns_per_ray",
    "ci_high_ns_per_ray",
    "timing_converged",
    "machine",
];

fn bvhq() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bvhq"))
}

fn spawn_study(out: &Path, shard: Option<&str>) -> Child {
    let mut c = bvhq();
    c.arg("study").args(SETTINGS).arg("--out").arg(out);
    if let Some(s) = shard {
        c.args(["--shard", s]);
    }
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn check(o: Output, what: &str) {
    assert!(o.status.success(), "{what} failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// Splits one CSV line at the commas outside double quotes.
fn fields(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quoted) = (Vec::new(), String::new(), false);
    for ch in line.chars() {
        match ch {
            '"' => {
                quoted = !quoted;
                cur.push(ch);
            }
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            _ => cur.push(ch),
        }
    }
    out.push(cur);
    out
}

/// The rows of `DIR/results.csv` without the timing columns, as a set (order ignored), and
/// the number of rows (so that a duplicated row is not hidden by the set).
fn rows_without_timing(dir: &Path) -> (BTreeSet<Vec<(String, String)>>, usize) {
    let csv = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut lines = csv.lines();
    let header = fields(lines.next().expect("results.csv has a header"));
    for c in TIMING_COLUMNS {
        assert!(header.iter().any(|h| h == c), "results.csv has no column {c}: {header:?}");
    }
    let mut n = 0;
    let set = lines
        .map(|l| {
            n += 1;
            let f = fields(l);
            assert_eq!(f.len(), header.len(), "{l}");
            header.iter().cloned().zip(f).filter(|(h, _)| !TIMING_COLUMNS.contains(&h.as_str())).collect()
        })
        .collect();
    (set, n)
}

fn column<'a>(row: &'a [(String, String)], name: &str) -> &'a str {
    &row.iter().find(|(h, _)| h == name).unwrap().1
}

/// The report's structure: its sections, tables, row labels and text, without the values that
/// depend on timing. Numbers become `#`, and so does `–` (a fit that time made unavailable); a
/// table row keeps its first two cells (its labels) and its cell count, since some cells are
/// verdicts drawn from correlations with time. Lines naming the folders are left out.
fn report_structure(dir: &Path, root: &Path) -> Vec<String> {
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    let root = root.display().to_string();
    md.lines()
        .filter(|l| !l.contains(&root))
        .map(|l| {
            let chars: Vec<char> = l.chars().collect();
            let mut s = String::new();
            let mut in_number = false;
            for (i, &ch) in chars.iter().enumerate() {
                let sign = ch == '-' && chars.get(i + 1).is_some_and(|c| c.is_ascii_digit());
                let digit = ch.is_ascii_digit() || sign || (in_number && (ch == '.' || ch == 'e'));
                if digit && !in_number {
                    s.push('#');
                }
                if !digit {
                    s.push(if ch == '–' { '#' } else { ch });
                }
                in_number = digit;
            }
            if s.starts_with('|') && !s.starts_with("|---") {
                let cells: Vec<&str> = s.split('|').collect();
                return format!("{} … ({} cells)", cells[..3.min(cells.len())].join("|"), cells.len());
            }
            s
        })
        .collect()
}

#[test]
fn two_shards_in_parallel_merge_to_the_unsharded_study() {
    let dir = tempfile::tempdir().unwrap();
    let root: PathBuf = dir.path().to_path_buf();
    let (one, s1, s2, merged) = (root.join("one"), root.join("shard1"), root.join("shard2"), root.join("merged"));

    // The two shards run at the same time, as two tasks of a job array would.
    let (a, b) = (spawn_study(&s1, Some("1/2")), spawn_study(&s2, Some("2/2")));
    check(a.wait_with_output().unwrap(), "shard 1/2");
    check(b.wait_with_output().unwrap(), "shard 2/2");
    check(spawn_study(&one, None).wait_with_output().unwrap(), "unsharded study");
    let report = bvhq().arg("report").arg(&s1).arg(&s2).arg("--out").arg(&merged).output().unwrap();
    check(report, "report over the shards");
    // The unsharded folder's report made the same way (a study's own report also lists its
    // settings; a merged one does not).
    let one_report = root.join("one-report");
    check(bvhq().arg("report").arg(&one).arg("--out").arg(&one_report).output().unwrap(), "report over one folder");

    // Each shard ran exactly one of the scenes, and they are different ones.
    let (rows1, n1) = rows_without_timing(&s1);
    let (rows2, n2) = rows_without_timing(&s2);
    let scenes = |rows: &BTreeSet<Vec<(String, String)>>| -> BTreeSet<String> {
        rows.iter().map(|r| column(r, "scene").to_string()).collect()
    };
    assert_eq!(scenes(&rows1).len(), 1, "{:?}", scenes(&rows1));
    assert_eq!(scenes(&rows2).len(), 1, "{:?}", scenes(&rows2));
    assert_ne!(scenes(&rows1), scenes(&rows2));
    assert!(n1 > 0 && n2 > 0);

    // The merge holds every row of both shards, and those are the rows of the unsharded run.
    let (merged_rows, nm) = rows_without_timing(&merged);
    let (one_rows, n_one) = rows_without_timing(&one);
    assert_eq!(nm, n1 + n2, "the merged results.csv must hold every shard's rows once");
    assert_eq!(n_one, nm);
    assert!(
        rows1.is_subset(&merged_rows) && rows2.is_subset(&merged_rows),
        "a shard's rows are missing from the merge"
    );
    assert_eq!(merged_rows, one_rows, "merged shards and the unsharded run differ beyond timing");
    // One build of bvhq made every row (docs/cluster.md: the shards must share the binary).
    let builds: BTreeSet<&str> = merged_rows.iter().map(|r| column(r, "build_id")).collect();
    assert_eq!(builds.len(), 1, "{builds:?}");
    let builders: BTreeSet<&str> = merged_rows.iter().map(|r| column(r, "builder")).collect();
    assert_eq!(builders, BTreeSet::from(["\"lbvh\"", "\"sweep_sah\""]));

    // The same report: the same sections, tables, rows and labels, numbers aside.
    let (m, o) = (report_structure(&merged, &root), report_structure(&one_report, &root));
    assert!(m.iter().any(|l| l.starts_with('|')), "report.md has no tables");
    assert_eq!(m, o, "the merged report's structure differs from the unsharded one");
}
