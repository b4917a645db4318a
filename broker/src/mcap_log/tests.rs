use std::path::{Path, PathBuf};

use serde_json::Value;
use sim::Verdict;

use super::*;
use crate::judge::VerdictSource;

fn meta(episode_id: u64) -> EpisodeMeta {
    EpisodeMeta {
        run_id: "test".into(),
        episode_id,
        actor_id: 1,
        env_id: 2,
        seed: 42,
        split: "train".into(),
        eval: false,
        episode_spec: serde_json::json!({"episode_id": episode_id, "seed": 42}),
        config_hash: "abc123".into(),
        image_width: 4,
        image_height: 3,
        ..EpisodeMeta::default()
    }
}

fn begin(meta: EpisodeMeta) -> LogEvent {
    LogEvent::Begin {
        meta: Box::new(meta),
        split: shm_schema::episode_split::NONE,
        spec_hash: 0,
    }
}

fn frame(step: u64) -> Vec<u8> {
    (0..4 * 3 * 3)
        .map(|i| (i as u64 * 7 + step) as u8)
        .collect()
}

fn step(step: u64) -> StepRecord {
    StepRecord {
        episode_id: 7,
        step,
        action: format!("ask(Is the red bowl the target object? {step})"),
        valid: true,
        answer: Some("Yes.".into()),
        reward: 0.5,
        terms: Some(sim::RewardTerms {
            useful: 0.5,
            ..sim::RewardTerms::default()
        }),
        judge: Some(JudgeRecord {
            verdict: Verdict {
                answer: "Yes.".into(),
                useful: true,
            },
            source: VerdictSource::Oracle,
            fallback: false,
            latency_us: 12,
            round_trip_us: 15,
        }),
        k: Some(2),
        ..StepRecord::default()
    }
}

pub(super) fn write_episode(dir: &Path, cfg: &McapLogConfig, steps: u64) -> PathBuf {
    let path = dir.join(episode_file_name(&meta(7)));
    let mut writer = EpisodeWriter::create(&path, cfg, &meta(7)).unwrap();
    for s in 0..steps {
        writer
            .write_frame(s, cfg.log_time_ns(s), 4, 3, &frame(s))
            .unwrap();
        writer.write_step(cfg.log_time_ns(s), &step(s)).unwrap();
    }
    writer
        .finish(&serde_json::json!({"success": true, "k": 2}))
        .unwrap()
}

fn count(summary: &McapSummary, topic: &str) -> u64 {
    summary
        .channels
        .iter()
        .find(|c| c.topic == topic)
        .map_or(0, |c| c.messages)
}

#[test]
fn selection_follows_config() {
    let cfg = McapLogConfig {
        every_nth_episode: 10,
        all_eval: true,
        ..McapLogConfig::default()
    };
    assert!(cfg.selects(20, false));
    assert!(!cfg.selects(21, false));
    assert!(cfg.selects(21, true));
    let none = McapLogConfig {
        every_nth_episode: 0,
        all_eval: false,
        ..McapLogConfig::default()
    };
    assert!(!none.selects(0, false) && !none.selects(0, true));
}

#[test]
fn episode_reads_back_with_the_mcap_crate() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig::default();
    let path = write_episode(dir.path(), &cfg, 5);
    let buf = std::fs::read(&path).unwrap();
    let mut frames = 0;
    let mut steps = Vec::new();
    for message in mcap::MessageStream::new(&buf).unwrap() {
        let message = message.unwrap();
        match message.channel.topic.as_str() {
            FRAME_TOPIC => {
                let schema = message.channel.schema.as_ref().unwrap();
                assert_eq!(schema.name, "foxglove.RawImage");
                assert_eq!(schema.encoding, "protobuf");
                let image = proto::decode_raw_image(&message.data).unwrap();
                assert_eq!((image.width, image.height, image.encoding), (4, 3, "rgb8"));
                assert_eq!(image.data, frame(frames).as_slice());
                assert_eq!(image.log_time_ns, message.log_time);
                frames += 1;
            }
            STEP_TOPIC => {
                steps.push(serde_json::from_slice::<StepRecord>(&message.data).unwrap());
            }
            _ => {}
        }
    }
    assert_eq!(frames, 5);
    assert_eq!(steps, (0..5).map(step).collect::<Vec<_>>());
    let summary = summarize(&path).unwrap();
    assert!(summary.complete);
    assert_eq!(count(&summary, FRAME_TOPIC), 5);
    assert_eq!(count(&summary, STEP_TOPIC), 5);
    assert_eq!(count(&summary, EPISODE_TOPIC), 1);
    assert_eq!(count(&summary, FINAL_TOPIC), 1);
    assert_eq!(summary.messages, 12);
    assert!(summary.chunks >= 1);
    let episode = &summary.metadata[METADATA_NAME];
    assert_eq!(episode["seed"], "42");
    assert_eq!(episode["config_hash"], "abc123");
    let back: EpisodeMeta = serde_json::from_str(&episode["episode"]).unwrap();
    // The writer adds how to read the file back.
    let expected = EpisodeMeta {
        format_version: LOG_FORMAT_VERSION,
        step_period_ns: cfg.step_period_ns,
        ..meta(7)
    };
    assert_eq!(back, expected);
    let info = summary.to_string();
    assert!(info.contains("complete"), "{info}");
    assert!(
        info.contains("/camera/rgb") && info.contains("foxglove.RawImage (protobuf)"),
        "{info}"
    );
}

#[test]
fn same_episode_same_bytes() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = McapLogConfig::default();
    let pa = write_episode(a.path(), &cfg, 4);
    let pb = write_episode(b.path(), &cfg, 4);
    assert_eq!(std::fs::read(pa).unwrap(), std::fs::read(pb).unwrap());
}

#[test]
fn png_frames_use_compressed_image() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig {
        frame_format: FrameFormat::Png,
        compression: ChunkCompression::Lz4,
        ..McapLogConfig::default()
    };
    let path = write_episode(dir.path(), &cfg, 2);
    let buf = std::fs::read(&path).unwrap();
    let mut seen = 0;
    for message in mcap::MessageStream::new(&buf).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == FRAME_TOPIC {
            assert_eq!(
                message.channel.schema.as_ref().unwrap().name,
                "foxglove.CompressedImage"
            );
            let fields = proto::decode_fields(&message.data).unwrap();
            let format = fields.iter().find(|(n, _)| *n == 3).unwrap();
            assert_eq!(format.1, proto::ProtoValue::Bytes(b"png"));
            let data = fields.iter().find(|(n, _)| *n == 2).unwrap();
            assert!(matches!(data.1, proto::ProtoValue::Bytes(d) if d.starts_with(b"\x89PNG")));
            seen += 1;
        }
    }
    assert_eq!(seen, 2);
}

#[test]
fn torn_file_reads_up_to_the_last_full_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig {
        flush_every_messages: 4,
        compression: ChunkCompression::None,
        ..McapLogConfig::default()
    };
    let path = dir.path().join("torn.mcap");
    let mut writer = EpisodeWriter::create(&path, &cfg, &meta(7)).unwrap();
    // The metadata goes to disk at creation; then steps 0-3 fill a chunk that is flushed
    // at the 4th message, and step 4 stays in the open chunk.
    for s in 0..5 {
        writer.write_step(cfg.log_time_ns(s), &step(s)).unwrap();
    }
    // A crash: no finish, no flush of the open chunk.
    std::mem::forget(writer);
    let summary = summarize(&path).unwrap();
    assert!(!summary.complete);
    assert!(summary.stopped_at.is_some());
    assert_eq!(count(&summary, EPISODE_TOPIC), 1);
    assert_eq!(count(&summary, STEP_TOPIC), 4);
    assert_eq!(summary.metadata[METADATA_NAME]["seed"], "42");
    // Torn anywhere, the file reads up to its last whole chunk: counts only grow with length.
    let full = std::fs::read(&path).unwrap();
    let mut last = 0;
    for cut in (mcap::MAGIC.len()..=full.len())
        .rev()
        .step_by(7)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
    {
        std::fs::write(&path, &full[..cut]).unwrap();
        let summary = summarize(&path).unwrap();
        let steps = count(&summary, STEP_TOPIC);
        assert!(
            steps >= last && steps <= 4,
            "cut {cut}: {steps} after {last}"
        );
        last = steps;
    }
    assert_eq!(last, 4);
}

#[test]
fn bad_frames_and_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig::default();
    let path = dir.path().join("x.mcap");
    let mut writer = EpisodeWriter::create(&path, &cfg, &meta(7)).unwrap();
    assert!(matches!(
        writer.write_frame(0, 0, 4, 3, &[0; 5]),
        Err(McapLogError::FrameSize { got: 5, .. })
    ));
    let not_mcap = dir.path().join("not.mcap");
    std::fs::write(&not_mcap, b"hello").unwrap();
    assert!(matches!(
        summarize(&not_mcap),
        Err(SummarizeError::NotMcap { .. })
    ));
    assert!(matches!(
        summarize(&dir.path().join("missing.mcap")),
        Err(SummarizeError::Read { .. })
    ));
}

#[test]
fn logger_thread_writes_and_closes_open_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig {
        dir: dir.path().to_path_buf(),
        ..McapLogConfig::default()
    };
    let logger = EpisodeLogger::spawn(cfg, sim::SimConfig::default()).unwrap();
    let key = (1, 2, 7);
    assert!(logger.send(begin(meta(7))));
    for s in 0..3 {
        assert!(logger.send(LogEvent::Frame {
            key,
            step: s,
            width: 4,
            height: 3,
            rgb: frame(s),
        }));
        logger.send(LogEvent::Step {
            key,
            record: Box::new(step(s)),
        });
    }
    logger.send(LogEvent::End {
        key,
        final_metrics: serde_json::json!({"success": false}),
    });
    let mut open = meta(8);
    open.episode_id = 8;
    logger.send(begin(open.clone()));
    logger.send(LogEvent::Step {
        key: (9, 9, 9),
        record: Box::new(step(0)),
    });
    let stats = logger.close();
    assert_eq!(stats.episodes_started, 2);
    assert_eq!(stats.episodes_finished, 1);
    assert_eq!((stats.frames_written, stats.steps_written), (3, 3));
    assert_eq!(stats.events_without_episode, 1);
    let finished = summarize(&dir.path().join(episode_file_name(&meta(7)))).unwrap();
    assert_eq!(count(&finished, FRAME_TOPIC), 3);
    let closed = summarize(&dir.path().join(episode_file_name(&open))).unwrap();
    assert!(closed.complete);
    assert_eq!(count(&closed, FINAL_TOPIC), 1);
}

#[test]
fn logger_drops_frames_beyond_its_queue_budget() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig {
        dir: dir.path().to_path_buf(),
        max_queued_frame_bytes: 10,
        ..McapLogConfig::default()
    };
    let logger = EpisodeLogger::spawn(cfg, sim::SimConfig::default()).unwrap();
    let dropped = !logger.send(LogEvent::Frame {
        key: (0, 0, 0),
        step: 0,
        width: 4,
        height: 3,
        rgb: frame(0),
    });
    assert!(dropped);
    assert_eq!(logger.close().frames_dropped, 1);
}

/// A small tmpfs mounted for one test, unmounted when dropped; None where mounting is
/// not allowed (not root, or no mount namespace), and the test says so and skips.
struct SmallDisk(tempfile::TempDir);

impl SmallDisk {
    fn mount(bytes: u64) -> Option<SmallDisk> {
        let dir = tempfile::tempdir().unwrap();
        let status = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status();
        match status {
            Ok(s) if s.success() => Some(SmallDisk(dir)),
            _ => {
                eprintln!("skipped: cannot mount a tmpfs here (needs root)");
                None
            }
        }
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg(self.0.path())
            .status();
    }
}

#[test]
fn a_full_disk_abandons_each_episode_once_and_logging_resumes_when_space_returns() {
    let Some(disk) = SmallDisk::mount(256 << 10) else {
        return;
    };
    let cfg = McapLogConfig {
        dir: disk.0.path().to_path_buf(),
        compression: ChunkCompression::None,
        flush_every_messages: 2,
        ..McapLogConfig::default()
    };
    let (width, height) = (64u32, 64u32);
    let episode = |logger: &EpisodeLogger, id: u64| {
        let mut m = meta(id);
        (m.image_width, m.image_height) = (width, height);
        assert!(logger.send(begin(m)));
        let key = (1, 2, id);
        for s in 0..5 {
            let rgb = (0..width * height * 3)
                .map(|i| (i as u64 * 31 + s) as u8)
                .collect();
            logger.send(LogEvent::Frame {
                key,
                step: s,
                width,
                height,
                rgb,
            });
            logger.send(LogEvent::Step {
                key,
                record: Box::new(step(s)),
            });
        }
        logger.send(LogEvent::End {
            key,
            final_metrics: serde_json::json!({"success": true}),
        });
    };
    // 20 episodes of ~61 KB each into 256 KiB.
    let logger = EpisodeLogger::spawn(cfg.clone(), sim::SimConfig::default()).unwrap();
    for id in 0..20 {
        episode(&logger, id);
    }
    let done = |s: &LoggerStats| s.episodes_finished + s.episodes_abandoned;
    // Not a time limit on the work: a stall (no episode settled for a minute) fails.
    let (mut last, mut since) = (0, std::time::Instant::now());
    while done(&logger.stats()) < 20 {
        let now = done(&logger.stats());
        if now != last {
            (last, since) = (now, std::time::Instant::now());
        }
        assert!(
            since.elapsed().as_secs() < 60,
            "the logger stalled: {:?}",
            logger.stats()
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let full = logger.stats();
    assert!(full.episodes_finished >= 1, "{full:?}");
    assert!(full.episodes_abandoned >= 10, "{full:?}");
    // Reported once per episode, not once per frame.
    assert_eq!(full.write_errors, full.episodes_abandoned, "{full:?}");
    assert_eq!(full.events_without_episode, 0, "{full:?}");
    let mut whole = 0;
    for entry in std::fs::read_dir(disk.0.path()).unwrap() {
        let path = entry.unwrap().path();
        // Every file reads (a torn one up to its last whole chunk) or is a clear error.
        match replay::read_episode(&path) {
            Ok(log) if log.torn.is_none() => {
                assert_eq!(log.frames.len(), 5, "{}", path.display());
                whole += 1;
            }
            Ok(_) => {}
            Err(e) => assert!(e.to_string().contains(&*path.to_string_lossy()), "{e}"),
        }
    }
    assert_eq!(whole, full.episodes_finished);

    // Space comes back: the same logger writes the next episode whole.
    for entry in std::fs::read_dir(disk.0.path()).unwrap() {
        std::fs::remove_file(entry.unwrap().path()).unwrap();
    }
    episode(&logger, 20);
    let stats = logger.close();
    assert_eq!(
        stats.episodes_finished,
        full.episodes_finished + 1,
        "{stats:?}"
    );
    let path = disk.0.path().join(episode_file_name(&meta(20)));
    assert_eq!(replay::read_episode(&path).unwrap().frames.len(), 5);
}

#[test]
fn spec_source_regenerates_and_checks_the_actors_hash() {
    let sim_cfg = sim::SimConfig::default();
    let pool = sim::generate_episodes(sim::Split::Train, 3, 11, &sim_cfg).unwrap();
    let hash = sim::spec_hash(&pool[2]);
    let mut specs = SpecSource::new(sim_cfg.clone());
    let identity = EpisodeMeta {
        pool_seed: 11,
        pool_size: 3,
        pool_index: 2,
        ..EpisodeMeta::default()
    };
    let train = shm_schema::episode_split::TRAIN;

    let mut meta = identity.clone();
    specs.fill(&mut meta, train, hash);
    assert_eq!(meta.spec_status, "regenerated");
    assert_eq!(meta.episode_spec, serde_json::to_value(&pool[2]).unwrap());
    assert_eq!(meta.sim_config, serde_json::to_value(&sim_cfg).unwrap());

    // An actor whose world config differs sends another hash: no spec, and why.
    let mut meta = identity.clone();
    specs.fill(&mut meta, train, hash ^ 1);
    assert!(meta.episode_spec.is_null());
    assert!(
        meta.spec_status.contains("[sim] config differs"),
        "{}",
        meta.spec_status
    );

    let mut meta = EpisodeMeta {
        pool_index: 7,
        ..identity.clone()
    };
    specs.fill(&mut meta, train, hash);
    assert!(meta.spec_status.contains("outside"), "{}", meta.spec_status);

    let mut meta = identity;
    specs.fill(&mut meta, shm_schema::episode_split::NONE, 0);
    assert!(meta.episode_spec.is_null());
    assert!(meta.spec_status.contains("no episode spec"));
}

#[test]
fn replay_reads_timeline_and_refuses_to_verify_without_a_spec() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig::default();
    let path = write_episode(dir.path(), &cfg, 3);
    let log = replay::read_episode(&path).unwrap();
    assert_eq!(log.steps, (0..3).map(step).collect::<Vec<_>>());
    assert_eq!(log.frames.len(), 3);
    assert_eq!(log.frames[1].rgb, frame(1));
    assert_eq!(log.frames[1].step, 1);
    assert!(log.torn.is_none());
    let timeline = replay::timeline(&log);
    assert!(timeline.contains("useful +0.5"), "{timeline}");
    assert!(timeline.contains("useful (oracle"), "{timeline}");
    // This log's spec is a stand-in, not a `sim::EpisodeSpec`.
    let err = replay::verify(&log).unwrap_err();
    assert!(
        err.to_string().contains("episode spec does not parse"),
        "{err}"
    );
    let mut bare = log.clone();
    bare.meta.episode_spec = Value::Null;
    bare.meta.spec_status = "the env has no episode spec".into();
    let err = replay::verify(&bare).unwrap_err();
    assert!(err.to_string().contains("no episode spec"), "{err}");

    let gif = dir.path().join("e.gif");
    replay::export_gif(&log, &gif).unwrap();
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"));
    let pngs = replay::export_frames(&log, &dir.path().join("frames")).unwrap();
    assert_eq!(pngs.len(), 3);
}

/// An actor that restarts (or a resumed run) counts its episodes from 0 again: the
/// second log of an episode id gets its own file, and the first stays whole.
#[test]
fn an_episode_id_logged_again_gets_a_new_file() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = McapLogConfig {
        dir: dir.path().to_path_buf(),
        ..McapLogConfig::default()
    };
    let logger = EpisodeLogger::spawn(cfg, sim::SimConfig::default()).unwrap();
    let key = (1, 2, 7);
    for steps in [2u64, 3] {
        assert!(logger.send(begin(meta(7))));
        for s in 0..steps {
            logger.send(LogEvent::Step {
                key,
                record: Box::new(step(s)),
            });
        }
        logger.send(LogEvent::End {
            key,
            final_metrics: serde_json::json!({"success": true}),
        });
    }
    let stats = logger.close();
    assert_eq!(stats.episodes_finished, 2);
    let first = dir.path().join(episode_file_name(&meta(7)));
    let again = unused_path(dir.path(), &episode_file_name(&meta(7)));
    assert_eq!(
        again.file_name().unwrap().to_str().unwrap(),
        "episode-00000007-a1-e2.r2.mcap",
        "the next free name after the two logged"
    );
    let second = dir.path().join("episode-00000007-a1-e2.r1.mcap");
    for (path, steps) in [(first, 2), (second, 3)] {
        let summary = summarize(&path).unwrap();
        assert!(summary.complete, "{}", path.display());
        assert_eq!(count(&summary, STEP_TOPIC), steps, "{}", path.display());
    }
}
