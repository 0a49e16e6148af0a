//! `ergodic bench roundtrip --stages`: the daemon's own per-stage timers (from its `stats`
//! reply) as a table, one histogram per stage, for the steps between two readings.

use ergodic_protocol::{StageBucket, StageTimes, Stats};

/// The stages' histograms of the steps after `before` up to `after` (bucket counts, sums and
/// counts subtracted; the maximum is the daemon's since its start, as it keeps no other).
pub fn between(before: &Stats, after: &Stats) -> Vec<StageTimes> {
    after
        .stages
        .iter()
        .map(|a| {
            let Some(b) = before.stages.iter().find(|b| b.stage == a.stage) else {
                return a.clone();
            };
            let buckets = a
                .buckets
                .iter()
                .filter_map(|x| {
                    let old = b
                        .buckets
                        .iter()
                        .find(|y| y.lo_ns == x.lo_ns)
                        .map_or(0, |y| y.count);
                    let count = x.count.saturating_sub(old);
                    (count > 0).then_some(StageBucket { count, ..*x })
                })
                .collect();
            StageTimes {
                stage: a.stage.clone(),
                count: a.count.saturating_sub(b.count),
                sum_ns: a.sum_ns.saturating_sub(b.sum_ns),
                max_ns: a.max_ns,
                buckets,
            }
        })
        .collect()
}

/// What each stage times, for the table's last column.
fn meaning(stage: &str) -> &'static str {
    match stage {
        "ingress" => "Zenoh callback: decode, key check, queue hand-off",
        "queue" => "until its worker runs (thread wake-up; none if stepped in the callback)",
        "check" => "log state, retry rule, validation",
        "log_record" => "frame the log record, write it (or hand it to the writer)",
        "engine" => "the controller's step (not the daemon's own)",
        "encode" => "make the command and encode it",
        "log_wait" => "wait until the record is logged",
        "send" => "publish the command / reply to the query",
        "own" => "per step: all of the above but the engine",
        "after" => "after the send: Rerun frame, recording line",
        _ => "",
    }
}

/// The table (markdown) under `title` and its CSV rows (`<label> stage <name>,count,p50,p99`),
/// times in us.
pub fn table(title: &str, label: &str, stages: &[StageTimes]) -> (String, String) {
    let mut out = format!(
        "{title}\n\n| stage | steps | p50 (us) | p90 (us) | p99 (us) | max (us) | mean (us) | what |\n|---|---|---|---|---|---|---|---|\n"
    );
    let mut csv = String::new();
    for s in stages {
        let q = |p: f64| s.quantile_ns(p) / 1e3;
        let mean = s.sum_ns as f64 / s.count.max(1) as f64 / 1e3;
        let (p50, p90, p99) = (q(0.5), q(0.9), q(0.99));
        let name = if s.stage == "own" {
            "**own (sum but engine)**".to_string()
        } else {
            s.stage.clone()
        };
        out += &format!(
            "| {name} | {} | {p50:.1} | {p90:.1} | {p99:.1} | {:.1} | {mean:.1} | {} |\n",
            s.count,
            s.max_ns as f64 / 1e3,
            meaning(&s.stage)
        );
        csv += &format!("{label} stage {},{},{p50:.2},{p99:.2}\n", s.stage, s.count);
    }
    (out, csv)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn stats(count: u64, lo: u64) -> Stats {
        Stats {
            stages: vec![StageTimes {
                stage: "own".into(),
                count,
                sum_ns: count * lo,
                max_ns: lo + 10,
                buckets: vec![StageBucket {
                    lo_ns: lo,
                    hi_ns: lo + 100,
                    count,
                }],
            }],
            ..Stats::default()
        }
    }

    #[test]
    fn between_two_readings_only_the_later_steps_count() {
        let (a, b) = (stats(3, 1000), stats(5, 1000));
        let d = between(&a, &b);
        assert_eq!(d[0].count, 2);
        assert_eq!(d[0].buckets[0].count, 2);
        assert_eq!(d[0].sum_ns, 2000);
        let (t, csv) = table("title", "x", &d);
        assert!(t.contains("| **own (sum but engine)** | 2 |"), "{t}");
        assert!(csv.starts_with("x stage own,2,"), "{csv}");
    }
}
