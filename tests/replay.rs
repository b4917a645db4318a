//! `askact replay` on logs the real broker wrote: a scripted policy plays the real world
//! through an actor, the broker judges its questions and logs every episode; then the
//! timeline, frame export and `--verify` run on those files, also on tampered, torn and
//! bogus ones. The same run twice logs the same bytes.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use broker::mcap_log::{proto, StepRecord, FRAME_TOPIC, STEP_TOPIC};

fn unique(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("rp-{tag}-{}-{nanos}", std::process::id())
}

mod common;
use common::askact;

fn signal(child: &Child, sig: &str) {
    let status = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn stop(child: Child, what: &str) {
    signal(&child, "-TERM");
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One short real run (broker, one sim actor with two envs, the scripted policy for
/// `steps` steps); returns the episode logs it wrote.
fn record_run(dir: &Path, tag: &str, steps: u64) -> Vec<PathBuf> {
    let prefix = unique(tag);
    let episodes = dir.join("episodes");
    let runtime = tempfile::tempdir().unwrap();
    let broker = askact()
        .args(["broker", "--prefix", &prefix])
        .args(["--judge", "oracle", "--log-every", "1", "--no-wall-clock"])
        .args(["--mcap-dir", episodes.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut gather = askact()
        .args(["gather", "--prefix", &prefix, "--steps", &steps.to_string()])
        .args(["--expect-actors", "1", "--step-timeout-s", "300"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(gather.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    let actor = askact()
        .args([
            "actor",
            "--prefix",
            &prefix,
            "--actor-id",
            "0",
            "--envs",
            "2",
        ])
        .args(["--height", "48", "--width", "64", "--env", "sim"])
        .args(["--judge", "broker", "--seed", "3"])
        .env("XDG_RUNTIME_DIR", runtime.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    for line in lines {
        line.unwrap();
    }
    assert!(gather.wait().unwrap().success());
    stop(actor, "actor");
    stop(broker, "broker");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&episodes)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "the broker logged nothing");
    files
}

fn replay(args: &[&str], file: &Path) -> Output {
    let runtime = tempfile::tempdir().unwrap();
    askact()
        .arg("replay")
        .args(args)
        .arg(file)
        .env("XDG_RUNTIME_DIR", runtime.path())
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn steps_of(file: &Path) -> Vec<StepRecord> {
    broker::mcap_log::replay::read_episode(file).unwrap().steps
}

/// A whole episode (the scripted expert succeeded) that asked at least one question.
fn finished_episode_with_a_question(files: &[PathBuf]) -> PathBuf {
    files
        .iter()
        .find(|f| {
            let steps = steps_of(f);
            steps.last().is_some_and(|s| s.done) && steps.iter().any(|s| s.judge.is_some())
        })
        .cloned()
        .unwrap_or_else(|| panic!("no finished episode that asked a question in {files:?}"))
}

#[test]
fn logged_episodes_reproduce_and_tampering_is_caught() {
    let tmp = tempfile::tempdir().unwrap();
    let files = record_run(tmp.path(), "verify", 60);
    for file in &files {
        let out = replay(&["--verify"], file);
        assert!(out.status.success(), "{}: {}", file.display(), text(&out));
        assert!(text(&out).contains("verify ok"), "{}", text(&out));
    }
    let episode = finished_episode_with_a_question(&files);
    let steps = steps_of(&episode);
    assert!(steps.iter().all(|s| s.terms.is_some() && s.k.is_some()));
    let total: f32 = steps.iter().map(|s| s.reward).sum();
    assert!(
        total > 5.0,
        "a finished expert episode earns the success bonus"
    );

    // The timeline names every step, its answer and verdict.
    let out = replay(&[], &episode);
    let timeline = text(&out);
    assert!(out.status.success(), "{timeline}");
    assert!(timeline.contains("instruction: "), "{timeline}");
    let asked = steps.iter().find(|s| s.judge.is_some()).unwrap();
    assert!(timeline.contains(&asked.action[..20]), "{timeline}");
    assert!(timeline.contains("useful"), "{timeline}");
    assert!(timeline.contains("[success]"), "{timeline}");

    // Frames come out as PNGs and as one GIF.
    let frames_dir = tmp.path().join("frames");
    let gif = tmp.path().join("episode.gif");
    let out = askact()
        .arg("replay")
        .arg(&episode)
        .arg("--frames")
        .arg(&frames_dir)
        .arg("--gif")
        .arg(&gif)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let pngs = std::fs::read_dir(&frames_dir).unwrap().count();
    assert_eq!(pngs, steps.len(), "one frame per step but the last");
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"));

    // One byte of one frame changed: verify names the step and the frame.
    let tampered = tmp.path().join("frame-tampered.mcap");
    broker::mcap_log::replay::rewrite_messages(&episode, &tampered, |topic, index, data| {
        if topic == FRAME_TOPIC && index == 2 {
            let image = proto::decode_raw_image(data).unwrap();
            let at = image.data.as_ptr() as usize - data.as_ptr() as usize + image.data.len() / 2;
            data[at] ^= 0x01;
        }
    })
    .unwrap();
    let out = replay(&["--verify"], &tampered);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("step 2: frame differs"),
        "{}",
        text(&out)
    );

    // One step record's reward changed: verify names the step and the field.
    let tampered = tmp.path().join("step-tampered.mcap");
    broker::mcap_log::replay::rewrite_messages(&episode, &tampered, |topic, index, data| {
        if topic == STEP_TOPIC && index == 1 {
            let mut record: StepRecord = serde_json::from_slice(data).unwrap();
            record.reward += 0.25;
            *data = serde_json::to_vec(&record).unwrap();
        }
    })
    .unwrap();
    let out = replay(&["--verify"], &tampered);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("step 2: reward differs"),
        "{}",
        text(&out)
    );

    // An untouched copy made the same way still verifies (the rewrite itself is faithful).
    let copy = tmp.path().join("copy.mcap");
    broker::mcap_log::replay::rewrite_messages(&episode, &copy, |_, _, _| {}).unwrap();
    assert!(replay(&["--verify"], &copy).status.success());

    // A torn file: the timeline reads what is there; verify refuses to call it whole.
    let bytes = std::fs::read(&episode).unwrap();
    let torn = tmp.path().join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = replay(&[], &torn);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("torn"), "{}", text(&out));
    let out = replay(&["--verify"], &torn);
    assert!(!out.status.success());
    assert!(text(&out).contains("is torn"), "{}", text(&out));
}

#[test]
fn bad_files_get_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("missing.mcap");
    let out = replay(&["--verify"], &missing);
    assert!(!out.status.success());
    assert!(text(&out).contains("cannot read"), "{}", text(&out));
    assert!(!text(&out).contains("panicked"), "{}", text(&out));

    let garbage = tmp.path().join("garbage.mcap");
    std::fs::write(&garbage, b"\x89MCAP0\r\n but then nothing sensible").unwrap();
    for args in [&[][..], &["--verify"], &["--info"]] {
        let out = replay(args, &garbage);
        assert!(!text(&out).contains("panicked"), "{}", text(&out));
        if args.is_empty() || args == ["--verify"] {
            assert!(!out.status.success(), "{args:?}: {}", text(&out));
            assert!(text(&out).contains("garbage.mcap"), "{}", text(&out));
        }
    }
    let not_mcap = tmp.path().join("text.mcap");
    std::fs::write(&not_mcap, b"hello").unwrap();
    let out = replay(&[], &not_mcap);
    assert!(!out.status.success());
    assert!(text(&out).contains("not an MCAP file"), "{}", text(&out));
}

#[test]
fn the_same_run_twice_logs_the_same_bytes() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let first = record_run(a.path(), "det-a", 40);
    let second = record_run(b.path(), "det-b", 40);
    let mut compared = 0;
    for file in &first {
        let steps = steps_of(file);
        // Episodes cut by the shutdown end wherever the signal lands; whole ones must match.
        if !steps.last().is_some_and(|s| s.done) {
            continue;
        }
        let twin = b.path().join("episodes").join(file.file_name().unwrap());
        assert!(
            second.contains(&twin),
            "{} missing from the second run",
            twin.display()
        );
        assert!(
            std::fs::read(file).unwrap() == std::fs::read(&twin).unwrap(),
            "{} differs between identical runs",
            file.display()
        );
        compared += 1;
    }
    assert!(compared > 0, "no finished episode to compare");
}
