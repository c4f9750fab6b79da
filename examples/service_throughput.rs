//! End-to-end capacity of the service on this machine: `plants` simulated plants running
//! as fast as possible and one diagnoser, all in one process on one loopback-free zenoh
//! session (so the figure is the pipeline's, not the network's). Reports samples
//! published, processed and dropped, and the processed rate.
//!
//! Run: `cargo run --release --example service_throughput -- [plants] [samples_per_plant]`

use std::sync::Arc;
use std::time::{Duration, Instant};

use markov_fdi::config::Config;
use markov_fdi::message::DiagnoserStatus;
use markov_fdi::offline::training::train::train_model;
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::plant::{PlantOptions, run_plant};
use markov_fdi::service::session::{self, SessionOptions};
use tokio_util::sync::CancellationToken;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let plants: usize = args.next().map_or(Ok(4), |a| a.parse())?;
    let samples: u64 = args.next().map_or(Ok(5000), |a| a.parse())?;
    let config = Config::paper();
    let model = train_model(&config, |_, _| {})?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let mut zc = session::zenoh_config(&SessionOptions::default())?;
        zc.insert_json5("listen/endpoints", "[]")
            .map_err(|e| e.to_string())?;
        let s = zenoh::open(zc).await.map_err(|e| e.to_string())?;
        let cancel = CancellationToken::new();
        let diag = tokio::spawn(run_diagnoser(
            s.clone(),
            Arc::new(config.clone()),
            Arc::new(model),
            DiagnoserOptions::default(),
            cancel.clone(),
        ));
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for i in 0..plants {
            tasks.push(tokio::spawn(run_plant(
                s.clone(),
                format!("t{i:02}"),
                config.clone(),
                i as u64,
                PlantOptions {
                    prefix: "fdi".into(),
                    rate_hz: None,
                    samples: Some(samples),
                    wait_for_subscriber: true,
                    publish_truth: false,
                    history: 0,
                },
                CancellationToken::new(),
            )));
        }
        let mut published = 0;
        for t in tasks {
            published += t.await??.published;
        }
        let t_pub = t0.elapsed();
        // Let the workers finish their queues (bounded wait), then stop.
        let status_key = "fdi/_diagnoser/diagnoser/status";
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut processed = 0;
        while Instant::now() < deadline {
            let replies = s.get(status_key).await.map_err(|e| e.to_string())?;
            if let Ok(r) = replies.recv_async().await
                && let Ok(sample) = r.result()
            {
                {
                    let v: DiagnoserStatus = serde_json::from_slice(&sample.payload().to_bytes())?;
                    processed = v.totals.counts.processed;
                    let rejected: u64 = v.totals.counts.rejected_total();
                    if processed + rejected >= published {
                        break;
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let t_all = t0.elapsed();
        cancel.cancel();
        let status = diag.await??;
        let rejected: u64 = status
            .plants
            .iter()
            .flat_map(|p| p.values())
            .flat_map(|c| c.counts.rejected.values())
            .sum();
        println!(
            "{plants} plants x {samples} samples: published {published} in {:.2} s, processed {processed} \
             (rejected {rejected}) in {:.2} s -> {:.0} samples/s end to end",
            t_pub.as_secs_f64(),
            t_all.as_secs_f64(),
            processed as f64 / t_all.as_secs_f64()
        );
        let _ = s.close().await;
        Ok::<(), Box<dyn std::error::Error>>(())
    })
}
