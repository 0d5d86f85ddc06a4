//! `xrfusion status [--json]`: asks the running hub what it sees.

use std::time::Duration;

use serde_json::Value;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the full status document as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<(), String> {
    let dir =
        xrfusion_ipc::transport::runtime_dir().map_err(|e| format!("runtime directory: {e}"))?;
    let status = xrfusion_ipc::query_status(&dir, Duration::from_secs(2)).map_err(|e| {
        format!("no hub answers in {} ({e}); start one with `xrfusion serve`", dir.display())
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&status).map_err(|e| e.to_string())?);
    } else {
        print!("{}", text(&status));
    }
    Ok(())
}

fn s(v: &Value) -> String {
    match v {
        Value::Null => "-".into(),
        Value::String(s) => s.clone(),
        Value::Number(n) => n.to_string(),
        other => other.to_string(),
    }
}

/// The human-readable form of the status document.
pub fn text(st: &Value) -> String {
    let mut out = String::new();
    let h = &st["hub"];
    out += &format!(
        "hub: pid {}, up {} s, {} engine steps, stages: {}\n",
        s(&h["pid"]),
        s(&h["uptime_s"]),
        s(&h["engine_steps"]),
        ["latency", "identification", "calibration", "fusion"]
            .iter()
            .map(|k| format!("{k} {}", s(&st["stages"][k])))
            .collect::<Vec<_>>()
            .join(", ")
    );
    out += "sources:\n";
    for src in st["sources"].as_array().into_iter().flatten() {
        out += &format!(
            "  {:<10} {:<9} {:<21} {:>8} pkts {:>7}/s  last {:>6} s ago  malformed {}  dropped {}  streams {}\n",
            s(&src["name"]),
            s(&src["protocol"]),
            s(&src["listen"]),
            s(&src["packets"]),
            s(&src["packets_per_s"]),
            s(&src["last_seen_s_ago"]),
            s(&src["malformed"]),
            s(&src["dropped"]),
            src["streams"].as_array().map_or(0, |a| a.len()),
        );
    }
    out += "systems:\n";
    for sys in st["systems"].as_array().into_iter().flatten() {
        let cal = &sys["calibration"];
        let cal = if cal.is_object() {
            format!(
                "{} (σ {:.1} mm, {:.2}°)",
                s(&cal["state"]),
                cal["sigma_mm"].as_f64().unwrap_or(0.0),
                cal["sigma_deg"].as_f64().unwrap_or(0.0)
            )
        } else {
            s(cal)
        };
        let lat = &sys["latency"];
        let lat = if lat.is_object() {
            format!("{:.1} ms ({})", lat["ms"].as_f64().unwrap_or(0.0), s(&lat["state"]))
        } else {
            s(lat)
        };
        let links = match &sys["links"] {
            Value::Array(a) => {
                format!("{} linked", a.iter().filter(|l| l["state"] == "linked").count())
            }
            other => s(other),
        };
        let placed = match &sys["placements"] {
            Value::Array(a) if a.is_empty() => String::new(),
            Value::Array(a) => {
                let each: Vec<String> = a
                    .iter()
                    .map(|p| format!("{} on {}", s(&p["stream"]), s(&p["segment"])))
                    .collect();
                format!("; placed {}", each.join(", "))
            }
            _ => String::new(),
        };
        out += &format!(
            "  {:<10} latency {lat}; calibration {cal}; links {links}{placed}\n",
            s(&sys["name"])
        );
    }
    out += "consumers:\n";
    let consumers = st["consumers"].as_array().cloned().unwrap_or_default();
    if consumers.is_empty() {
        out += "  (none)\n";
    }
    for c in consumers {
        out += &format!(
            "  #{} {} {:?} runtime {:?}, {} pose batches, last {} s ago\n",
            s(&c["id"]),
            s(&c["kind"]),
            s(&c["name"]),
            s(&c["runtime"]),
            s(&c["pose_batches"]),
            s(&c["last_seen_s_ago"])
        );
    }
    let sk = &st["skeleton"];
    out += &if sk.is_object() {
        format!(
            "skeleton: {} joints, {} valid, {} tracked\n",
            s(&sk["joints"]),
            s(&sk["valid"]),
            s(&sk["tracked"])
        )
    } else {
        format!("skeleton: {}\n", s(sk))
    };
    out
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::text;

    #[test]
    fn the_text_names_each_placed_tracker_and_its_segment() {
        let st = json!({ "systems": [
            { "name": "vmc", "latency": "not built", "calibration": "not built", "links": [],
              "placements": [{ "stream": "LHR-WAIST", "segment": "hips" },
                             { "stream": "LHR-FOOT", "segment": "left_foot" }] },
            { "name": "kinect", "latency": "not built", "calibration": "not built", "links": [],
              "placements": [] },
        ]});
        let out = text(&st);
        let line = |name: &str| out.lines().find(|l| l.trim_start().starts_with(name)).unwrap();
        assert!(
            line("vmc").ends_with("; placed LHR-WAIST on hips, LHR-FOOT on left_foot"),
            "{out}"
        );
        assert!(!line("kinect").contains("placed"), "{out}");
    }
}
