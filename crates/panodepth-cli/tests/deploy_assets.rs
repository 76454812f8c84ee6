//! The deployment assets against the real service (`deploy/`):
//!
//! - every metric named by a PromQL expression of the Grafana dashboard
//!   (`deploy/grafana/dashboards/panodepth.json`) and of the Prometheus rules
//!   (`deploy/prometheus/rules/panodepth.yml`) is one that `panodepth serve` really exports: the list
//!   comes from scraping `/metrics` of the real binary after unary and streaming calls;
//! - `panodepth health --server URL` exits 0 on a SERVING server and non-zero on a NOT_SERVING
//!   (still loading) or unreachable one.
//!
//! The dashboard is read with `serde_json`; no YAML crate is a dependency, so the rules file is
//! read line by line, and a PromQL identifier scanner lives here (promtool, run by
//! `deploy/check.sh`, validates the YAML and PromQL fully, and a real Prometheus evaluates it
//! there).

mod service_support;

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use panodepth::pipeline::Mode;
use panodepth::server::client;
use serde_json::Value;
use service_support::{Server, free_port, pair, request};

fn deploy_file(rel: &str) -> PathBuf {
    service_support::repo_root().join("deploy").join(rel)
}

fn read(rel: &str) -> String {
    let path = deploy_file(rel);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

// ------------------------------------------------------------------------------------------------
// PromQL: the metric names an expression selects.

/// Aggregation operators (they may be followed by `by (...)` before their parenthesis).
const AGGREGATIONS: &[&str] = &[
    "sum", "min", "max", "avg", "group", "stddev", "stdvar", "count", "count_values", "bottomk", "topk", "quantile",
    "limitk", "limit_ratio",
];
/// Keywords that are not metric names; those marked take a parenthesised label list.
const LABEL_LIST_KEYWORDS: &[&str] = &["by", "without", "on", "ignoring", "group_left", "group_right"];
const OTHER_KEYWORDS: &[&str] = &["bool", "and", "or", "unless", "offset", "atan2", "inf", "nan"];

/// Every metric name selected by `expr`: identifiers that are not functions, aggregations,
/// keywords, label names (in `{...}` or `by (...)`), durations, numbers, strings or `$variables`.
fn metric_names(expr: &str) -> BTreeSet<String> {
    let c: Vec<char> = expr.chars().collect();
    let n = c.len();
    let mut out = BTreeSet::new();
    let mut i = 0;
    let skip_ws = |mut j: usize| {
        while j < n && c[j].is_whitespace() {
            j += 1;
        }
        j
    };
    // Index after the string starting at `j` (quote char at c[j]).
    let skip_string = |j: usize| {
        let q = c[j];
        let mut k = j + 1;
        while k < n && c[k] != q {
            if c[k] == '\\' && q != '`' {
                k += 1;
            }
            k += 1;
        }
        k + 1
    };
    // Index after the bracket group opening at `j`, strings inside skipped.
    let skip_group = |j: usize, open: char, close: char| {
        let mut depth = 0;
        let mut k = j;
        while k < n {
            match c[k] {
                '"' | '\'' | '`' => {
                    k = skip_string(k);
                    continue;
                }
                ch if ch == open => depth += 1,
                ch if ch == close => {
                    depth -= 1;
                    if depth == 0 {
                        return k + 1;
                    }
                }
                _ => {}
            }
            k += 1;
        }
        n
    };
    let ident_char = |ch: char| ch.is_ascii_alphanumeric() || ch == '_' || ch == ':';
    while i < n {
        let ch = c[i];
        if matches!(ch, '"' | '\'' | '`') {
            i = skip_string(i);
        } else if ch == '{' {
            i = skip_group(i, '{', '}');
        } else if ch == '[' {
            i = skip_group(i, '[', ']');
        } else if ch == '#' {
            while i < n && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '$' {
            i += 1;
            if i < n && c[i] == '{' {
                i = skip_group(i, '{', '}');
            }
            while i < n && ident_char(c[i]) {
                i += 1;
            }
        } else if ch.is_ascii_digit() || (ch == '.' && i + 1 < n && c[i + 1].is_ascii_digit()) {
            // Numbers and durations (0.99, 1e3, 0x1f, 5m, 1h30m).
            while i < n && (c[i].is_ascii_alphanumeric() || c[i] == '.' || (matches!(c[i], '+' | '-') && matches!(c[i - 1], 'e' | 'E'))) {
                i += 1;
            }
        } else if ch.is_ascii_alphabetic() || ch == '_' || ch == ':' {
            let start = i;
            while i < n && ident_char(c[i]) {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            let next = skip_ws(i);
            let lower = word.to_ascii_lowercase();
            if LABEL_LIST_KEYWORDS.contains(&lower.as_str()) {
                if next < n && c[next] == '(' {
                    i = skip_group(next, '(', ')');
                }
            } else if AGGREGATIONS.contains(&lower.as_str()) || OTHER_KEYWORDS.contains(&lower.as_str()) {
                // operator or keyword
            } else if next < n && c[next] == '(' {
                // function call
            } else {
                out.insert(word);
            }
        } else {
            i += 1;
        }
    }
    out
}

/// The PromQL inside a Grafana variable query: `label_values(EXPR, label)` → EXPR,
/// `label_values(label)` → nothing; anything else is taken as PromQL.
fn variable_promql(query: &str) -> Option<String> {
    let q = query.trim();
    if let Some(inner) = q.strip_prefix("label_values(").and_then(|r| r.strip_suffix(')')) {
        return inner.rfind(',').map(|k| inner[..k].to_owned());
    }
    Some(q.to_owned())
}

/// (where, expr) for every `expr` field anywhere in the dashboard and every variable query.
fn dashboard_exprs(dashboard: &Value) -> Vec<(String, String)> {
    fn walk(v: &Value, title: &str, out: &mut Vec<(String, String)>) {
        match v {
            Value::Object(fields) => {
                let title = v.get("title").and_then(Value::as_str).unwrap_or(title).to_owned();
                for (k, x) in fields {
                    if k == "expr" {
                        if let Some(e) = x.as_str() {
                            out.push((format!("panel {title:?}"), e.to_owned()));
                        }
                    } else {
                        walk(x, &title, out);
                    }
                }
            }
            Value::Array(items) => items.iter().for_each(|x| walk(x, title, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(dashboard.get("panels").expect("dashboard has no panels"), "", &mut out);
    if let Some(vars) = dashboard.get("templating").and_then(|t| t.get("list")) {
        for v in vars.as_array().map_or(&[][..], Vec::as_slice) {
            if v.get("type").and_then(Value::as_str) != Some("query") {
                continue;
            }
            let name = v.get("name").and_then(Value::as_str).unwrap_or("?");
            let query = match v.get("query") {
                Some(Value::String(s)) => s.clone(),
                Some(q @ Value::Object(_)) => q.get("query").and_then(Value::as_str).unwrap_or_default().to_owned(),
                _ => String::new(),
            };
            if let Some(e) = variable_promql(&query) {
                out.push((format!("variable {name}"), e));
            }
        }
    }
    out
}

// ------------------------------------------------------------------------------------------------
// The rules file, line by line: `expr:` (inline, quoted or a block scalar) and `record:`.

struct Rules {
    exprs: Vec<(String, String)>,
    recorded: BTreeSet<String>,
}

fn unquote(v: &str) -> String {
    let v = v.trim();
    if v.len() >= 2 && ((v.starts_with('"') && v.ends_with('"')) || (v.starts_with('\'') && v.ends_with('\''))) {
        v[1..v.len() - 1].to_owned()
    } else {
        v.to_owned()
    }
}

fn parse_rules(text: &str) -> Rules {
    let lines: Vec<&str> = text.lines().collect();
    let mut exprs = Vec::new();
    let mut recorded = BTreeSet::new();
    let mut current = String::from("?");
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i];
        let body = line.trim_start().trim_start_matches("- ");
        let key_col = line.len() - body.len();
        if let Some(v) = body.strip_prefix("record:") {
            current = unquote(v);
            recorded.insert(current.clone());
        } else if let Some(v) = body.strip_prefix("alert:") {
            current = unquote(v);
        } else if let Some(v) = body.strip_prefix("expr:") {
            let v = v.trim();
            if v.starts_with('|') || v.starts_with('>') {
                let mut block = Vec::new();
                while i + 1 < lines.len() {
                    let next = lines[i + 1];
                    let indent = next.len() - next.trim_start().len();
                    if !next.trim().is_empty() && indent <= key_col {
                        break;
                    }
                    block.push(next.trim());
                    i += 1;
                }
                exprs.push((current.clone(), block.join("\n")));
            } else {
                exprs.push((current.clone(), unquote(v)));
            }
        }
        i += 1;
    }
    Rules { exprs, recorded }
}

// ------------------------------------------------------------------------------------------------
// The real service's metric names.

/// Sample names (`foo_bucket`, `foo_sum`, ...) and `# TYPE` names of a Prometheus text exposition.
fn exported_names(exposition: &str) -> BTreeSet<String> {
    let body = exposition.split_once("\r\n\r\n").map_or(exposition, |(_, b)| b);
    let mut names = BTreeSet::new();
    for line in body.lines() {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            if let Some(name) = rest.split_whitespace().next() {
                names.insert(name.to_owned());
            }
        } else if !line.starts_with('#') && !line.trim().is_empty() {
            let end = line.find(['{', ' ']).unwrap_or(line.len());
            names.insert(line[..end].to_owned());
        }
    }
    names
}

/// Starts the real server, makes a unary call in every mode and a two-frame stream (so every
/// counter and histogram exists), and returns what `/metrics` lists.
async fn served_metric_names() -> BTreeSet<String> {
    let server = Server::start_serving(&[]).await;
    let mut c = client::connect(&server.url).await.unwrap();
    let room = pair(3);
    for mode in [Mode::Fused, Mode::Network, Mode::Sgm] {
        c.estimate(request("deploy-assets", &room, mode)).await.unwrap();
    }
    let frames = vec![request("f0", &room, Mode::Fused), request("f1", &room, Mode::Sgm)];
    let mut answers = c.estimate_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    while answers.message().await.unwrap().is_some() {}
    let names = exported_names(&server.scrape());
    assert!(
        names.iter().filter(|n| n.starts_with("panodepth_")).count() >= 10,
        "the scrape lists too few panodepth_ series: {names:?}"
    );
    names
}

/// Series Prometheus itself adds to every target (the alerts and dashboard use `up`).
const PROMETHEUS_SYNTHETIC: &[&str] = &["up"];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_and_rules_name_only_exported_metrics() {
    let dashboard: Value = serde_json::from_str(&read("grafana/dashboards/panodepth.json")).expect("the Grafana dashboard is not valid JSON");
    assert!(dashboard.get("uid").and_then(Value::as_str).is_some(), "the dashboard needs a uid (provisioning keys on it)");
    let rules = parse_rules(&read("prometheus/rules/panodepth.yml"));
    let dash = dashboard_exprs(&dashboard);
    assert!(dash.len() >= 15, "only {} dashboard queries found: {dash:?}", dash.len());
    assert!(rules.exprs.len() >= 10 && rules.recorded.len() >= 5, "rules file read wrongly: {} exprs", rules.exprs.len());

    let exported = served_metric_names().await;
    let known = |name: &str| exported.contains(name) || rules.recorded.contains(name) || PROMETHEUS_SYNTHETIC.contains(&name);

    let mut unknown = Vec::new();
    let mut dash_names = BTreeSet::new();
    for (source, list) in [("dashboard", &dash), ("rules", &rules.exprs)] {
        for (place, expr) in list {
            let names = metric_names(expr);
            assert!(!names.is_empty(), "{source} {place}: no metric found in {expr:?}");
            for name in names {
                if !known(&name) {
                    unknown.push(format!("{source} {place}: `{name}` in {expr:?}"));
                }
                if source == "dashboard" {
                    dash_names.insert(name);
                }
            }
        }
    }
    assert!(
        unknown.is_empty(),
        "metrics the service does not export:\n  {}\nexported: {:?}",
        unknown.join("\n  "),
        exported.iter().filter(|n| n.starts_with("panodepth_")).collect::<Vec<_>>()
    );
    // What the dashboard must show (issue 7): request rate, errors (same counter), latency per stage,
    // queue / in flight, batch size, the execution provider.
    for needed in [
        "panodepth_requests_total",
        "panodepth_stage_duration_seconds_bucket",
        "panodepth_requests_in_flight",
        "panodepth_queue_wait_seconds_bucket",
        "panodepth_batch_size_bucket",
        "panodepth_execution_provider_info",
    ] {
        assert!(dash_names.contains(needed), "the dashboard shows no panel over {needed}");
    }
}

#[test]
fn metric_name_scanner_skips_functions_labels_and_variables() {
    let e = r#"histogram_quantile(0.99, sum by (le, stage) (rate(foo_bucket{job=~"$job", a="b}{c", stage!~'x'}[$__rate_interval])))
        / on (job, instance) group_left (provider) bar:recorded offset 5m
        + count without (x) (baz) * 1e-3 > bool 0.5 and sum(rate(qux[1h30m])) unless absent(up{job="p"}) # trailing comment foo_comment"#;
    let names: Vec<String> = metric_names(e).into_iter().collect();
    assert_eq!(names, ["bar:recorded", "baz", "foo_bucket", "qux", "up"]);
    assert_eq!(variable_promql(r#"label_values(panodepth_model_info{job=~"$job"}, instance)"#).as_deref(), Some(r#"panodepth_model_info{job=~"$job"}"#));
    assert_eq!(variable_promql("label_values(job)"), None);
}

#[test]
fn json_parser_and_rules_reader_handle_what_the_assets_use() {
    let parse = serde_json::from_str::<Value>;
    let v = parse(r#"{"a": [1, -2.5e3, true, null, "x\"\u00e9\ud83d\ude00"], "b": {}}"#).unwrap();
    assert_eq!(v["a"][4], Value::from("x\"é😀"));
    assert_eq!(v["a"][1].as_f64(), Some(-2500.0));
    assert!(parse(r#"{"a": 1,}"#).is_err() && parse("[1] 2").is_err());
    let rules = parse_rules(
        "groups:\n  - name: g\n    rules:\n      - record: a:b\n        expr: sum(x)\n      - alert: A\n        expr: |\n          y\n            > 1\n        for: 1m\n      - alert: B\n        expr: \"z == 0\"\n",
    );
    assert_eq!(rules.recorded.iter().collect::<Vec<_>>(), ["a:b"]);
    let exprs: Vec<_> = rules.exprs.iter().map(|(w, e)| format!("{w}={e}")).collect();
    assert_eq!(exprs, ["a:b=sum(x)", "A=y\n> 1", "B=z == 0"]);
}

// ------------------------------------------------------------------------------------------------
// `panodepth health`

fn health(url: &str) -> Output {
    Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["health", "--server", url])
        .env_remove("PANODEPTH_SERVER")
        .output()
        .expect("running panodepth health")
}

fn describe(out: &Output) -> String {
    format!(
        "exit {:?}, stdout {:?}, stderr {:?}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_command_exits_zero_only_when_serving() {
    // Nothing listens: non-zero, and says it could not connect.
    let nowhere = format!("http://127.0.0.1:{}", free_port());
    let out = health(&nowhere);
    assert!(!out.status.success(), "unreachable server: {}", describe(&out));
    assert!(String::from_utf8_lossy(&out.stderr).contains("connecting to"), "unreachable server: {}", describe(&out));

    // Loading (held for a while by a model that arrives late): NOT_SERVING, non-zero.
    let server = Server::start_loading_slowly(Duration::from_secs(4), &[]);
    let out = health(&server.url);
    assert!(!out.status.success(), "server still loading: {}", describe(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "NOT_SERVING", "{}", describe(&out));

    // Loaded and warmed: SERVING, exit 0.
    server.wait_serving().await;
    let deadline = Instant::now() + Duration::from_secs(10);
    let out = loop {
        let out = health(&server.url);
        if out.status.success() || Instant::now() > deadline {
            break out;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(out.status.success(), "serving server: {}", describe(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "SERVING");
}
