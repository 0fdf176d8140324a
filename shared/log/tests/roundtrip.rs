use std::{
    collections::BTreeMap,
    fs,
    io::BufWriter,
    path::{Path, PathBuf},
};

use prost::Message;
use rtexpo_log::{
    DemoStep, EpisodeEnd, FILE_DESCRIPTOR_SET, LogWriter, Name, RunInfo, Scalar, now_ns, part_path,
    read_messages,
};

/// A fresh, empty directory for one test.
fn test_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("rtexpo-log")
        .join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

struct Written {
    steps: Vec<(u64, DemoStep)>,
    ends: Vec<(u64, EpisodeEnd)>,
    scalars: Vec<(u64, Scalar)>,
    info: (u64, RunInfo),
}

const EPISODES: u64 = 30;
const STEPS: u32 = 100;

fn step(episode: u64, step: u32) -> DemoStep {
    let x = episode as f32 * 1000.0 + step as f32;
    DemoStep {
        episode,
        step,
        policy_obs: (0..17).map(|i| x + i as f32 * 0.25).collect(),
        critic_obs: (0..29).map(|i| -x - i as f32).collect(),
        action: (0..6).map(|i| (x * 0.001 + i as f32).sin()).collect(),
        reward: x * 0.5,
        terminated: step == STEPS - 1 && episode.is_multiple_of(2),
        truncated: step == STEPS - 1 && episode % 2 == 1,
        success: step == STEPS - 1 && episode.is_multiple_of(3),
        intended_action: (0..6).map(|i| (x * 0.002 + i as f32).cos()).collect(),
    }
}

/// Writes `EPISODES` episodes (3000 steps), flushing at each episode end, without finishing.
fn write_log(log: &mut LogWriter) -> Written {
    let info_ch = log.channel::<RunInfo>("/run_info").unwrap();
    let step_ch = log.channel::<DemoStep>("/demo/step").unwrap();
    let end_ch = log.channel::<EpisodeEnd>("/demo/episode_end").unwrap();
    let scalar_ch = log.channel::<Scalar>("/scalar").unwrap();
    // Asking again gives the same channel.
    assert_eq!(
        format!("{:?}", log.channel::<DemoStep>("/demo/step").unwrap()),
        format!("{step_ch:?}")
    );

    let info = RunInfo {
        task: "reach".into(),
        command: "rtexpo collect --episodes 30".into(),
        config_json: r#"{"seed":7}"#.into(),
        git_commit: "0123abcd".into(),
    };
    let t0 = now_ns();
    log.write(&info_ch, t0, &info).unwrap();
    let mut written = Written {
        steps: Vec::new(),
        ends: Vec::new(),
        scalars: Vec::new(),
        info: (t0, info),
    };
    let mut t = t0;
    for episode in 0..EPISODES {
        let mut ret = 0.0;
        for s in 0..STEPS {
            t += 1_000_000;
            let msg = step(episode, s);
            ret += msg.reward;
            log.write(&step_ch, t, &msg).unwrap();
            written.steps.push((t, msg));
            if s % 10 == 0 {
                let scalar = Scalar {
                    name: "reward".into(),
                    value: f64::from(ret) / 3.0,
                    step: episode * u64::from(STEPS) + u64::from(s),
                };
                log.write(&scalar_ch, t, &scalar).unwrap();
                written.scalars.push((t, scalar));
            }
        }
        let end = EpisodeEnd {
            episode,
            seed: 1000 + episode,
            length: STEPS,
            episode_return: ret,
            success: episode % 3 == 0,
            actor_id: (episode % 4) as u32,
        };
        log.write(&end_ch, t, &end).unwrap();
        written.ends.push((t, end));
        log.flush().unwrap();
    }
    written
}

#[test]
fn roundtrip_and_rename() {
    let dir = test_dir("roundtrip");
    let path = dir.join("run.mcap");
    let part = dir.join("run.mcap.part");
    assert_eq!(part_path(&path), part);

    let mut log = LogWriter::create(&path).unwrap();
    assert_eq!(log.path(), path);
    assert!(part.exists(), ".part exists while writing");
    assert!(!path.exists(), "final file does not exist while writing");
    let written = write_log(&mut log);
    assert_eq!(log.finish().unwrap(), path);
    assert!(!part.exists(), ".part is gone after finish");
    assert!(path.exists(), "final file exists after finish");

    let steps: Vec<(u64, DemoStep)> = read_messages(&path, "/demo/step").unwrap();
    assert_eq!(steps.len(), 3000);
    assert_eq!(steps, written.steps);
    let ends: Vec<(u64, EpisodeEnd)> = read_messages(&path, "/demo/episode_end").unwrap();
    assert_eq!(ends, written.ends);
    let scalars: Vec<(u64, Scalar)> = read_messages(&path, "/scalar").unwrap();
    assert_eq!(scalars, written.scalars);
    let info: Vec<(u64, RunInfo)> = read_messages(&path, "/run_info").unwrap();
    assert_eq!(info, vec![written.info]);
}

#[test]
fn creates_parent_directories() {
    let dir = test_dir("parents");
    let path = dir.join("a/b/run.mcap");
    let mut log = LogWriter::create(&path).unwrap();
    let ch = log.channel::<Scalar>("/scalar").unwrap();
    log.write(&ch, 5, &Scalar::default()).unwrap();
    log.finish().unwrap();
    assert_eq!(
        read_messages::<Scalar>(&path, "/scalar").unwrap(),
        vec![(5, Scalar::default())]
    );
}

#[test]
fn drop_without_finish_still_finishes_and_renames() {
    let dir = test_dir("drop");
    let path = dir.join("run.mcap");
    let written = {
        let mut log = LogWriter::create(&path).unwrap();
        write_log(&mut log)
    };
    assert!(!part_path(&path).exists());
    let ends: Vec<(u64, EpisodeEnd)> = read_messages(&path, "/demo/episode_end").unwrap();
    assert_eq!(ends, written.ends);
}

#[test]
fn killed_writer_leaves_flushed_messages_in_part_file() {
    let dir = test_dir("killed");
    let path = dir.join("run.mcap");
    let part = part_path(&path);
    let mut log = LogWriter::create(&path).unwrap();
    let written = write_log(&mut log);
    // Unflushed messages after the last episode end may be lost.
    let ch = log.channel::<Scalar>("/scalar").unwrap();
    log.write(&ch, 1, &Scalar::default()).unwrap();
    // Simulate a process killed mid-run: no finish, no Drop.
    std::mem::forget(log);
    assert!(part.exists());
    assert!(!path.exists());

    // The strict reader refuses the unfinished file with a clear error...
    let err = read_messages::<DemoStep>(&part, "/demo/step").unwrap_err();
    assert!(err.to_string().contains("not a valid MCAP file"), "{err:#}");

    // ...but every flushed message is in it, readable up to the cut.
    let bytes = fs::read(&part).unwrap();
    let mut ends = Vec::new();
    let mut steps = 0;
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .unwrap();
    for message in stream {
        let Ok(message) = message else { break };
        match message.channel.topic.as_str() {
            "/demo/episode_end" => ends.push((
                message.log_time,
                EpisodeEnd::decode(&message.data[..]).unwrap(),
            )),
            "/demo/step" => steps += 1,
            _ => {}
        }
    }
    assert_eq!(steps, written.steps.len());
    assert_eq!(ends, written.ends);
}

#[test]
fn truncated_corrupt_and_missing_files_give_errors() {
    let dir = test_dir("truncated");
    let path = dir.join("run.mcap");
    let mut log = LogWriter::create(&path).unwrap();
    write_log(&mut log);
    log.finish().unwrap();
    let bytes = fs::read(&path).unwrap();

    let cut = dir.join("cut.mcap");
    let lengths = [
        0,
        1,
        8,
        20,
        bytes.len() / 3,
        bytes.len() / 2,
        bytes.len() - 9,
        bytes.len() - 1,
    ];
    for len in lengths {
        fs::write(&cut, &bytes[..len]).unwrap();
        let err = read_messages::<DemoStep>(&cut, "/demo/step").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!("{}: not a valid MCAP file: ", cut.display())),
            "length {len}: {msg}"
        );
        assert!(!msg.contains('\n'), "one line: {msg}");
    }

    let mut garbage = bytes.clone();
    for b in &mut garbage[100..200] {
        *b ^= 0x5a;
    }
    fs::write(&cut, &garbage).unwrap();
    let err = read_messages::<DemoStep>(&cut, "/demo/step").unwrap_err();
    assert!(err.to_string().contains("not a valid MCAP file"), "{err:#}");

    let missing = dir.join("missing.mcap");
    let err = read_messages::<DemoStep>(&missing, "/demo/step").unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.starts_with(&format!("{}: cannot read", missing.display())),
        "{msg}"
    );
}

#[test]
fn wrong_topic_or_type_gives_errors() {
    let dir = test_dir("topics");
    let path = dir.join("run.mcap");
    let mut log = LogWriter::create(&path).unwrap();
    let ch = log.channel::<Scalar>("/scalar").unwrap();
    log.channel::<EpisodeEnd>("/empty").unwrap();
    log.write(&ch, 1, &Scalar::default()).unwrap();
    log.finish().unwrap();

    let err = read_messages::<DemoStep>(&path, "/scalar").unwrap_err();
    assert!(
        err.to_string()
            .contains("topic /scalar holds rtexpo.Scalar (protobuf), not rtexpo.DemoStep"),
        "{err}"
    );
    let err = read_messages::<Scalar>(&path, "/scalars").unwrap_err();
    assert!(
        err.to_string()
            .contains("no topic /scalars (topics: /empty, /scalar)"),
        "{err}"
    );
    assert!(
        read_messages::<EpisodeEnd>(&path, "/empty")
            .unwrap()
            .is_empty()
    );
    assert!(read_messages::<Scalar>(&path, "/empty").is_err());
}

#[test]
fn undecodable_message_gives_error() {
    let dir = test_dir("undecodable");
    let path = dir.join("bad.mcap");
    {
        let file = fs::File::create(&path).unwrap();
        let mut w = mcap::Writer::new(BufWriter::new(file)).unwrap();
        let schema = w
            .add_schema("rtexpo.DemoStep", "protobuf", FILE_DESCRIPTOR_SET)
            .unwrap();
        let channel = w
            .add_channel(schema, "/demo/step", "protobuf", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 3,
            log_time: 42,
            publish_time: 42,
        };
        // Field 3 (policy_obs, packed floats) claiming 100 bytes that are not there.
        w.write_to_known_channel(&header, &[0x1a, 100, 0, 0])
            .unwrap();
        w.finish().unwrap();
    }
    let err = read_messages::<DemoStep>(&path, "/demo/step").unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("message 3 on /demo/step (log time 42) is not a valid rtexpo.DemoStep"),
        "{msg}"
    );
}

#[test]
fn schemas_carry_the_file_descriptor_set() {
    let dir = test_dir("schema");
    let path = dir.join("run.mcap");
    let mut log = LogWriter::create(&path).unwrap();
    write_log(&mut log);
    log.finish().unwrap();

    let bytes = fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(summary.schemas.len(), 4, "one schema per message type");
    assert_eq!(summary.channels.len(), 4);
    for channel in summary.channels.values() {
        assert_eq!(channel.message_encoding, "protobuf");
        let schema = channel.schema.as_ref().expect("channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        assert!(schema.name.starts_with("rtexpo."), "{}", schema.name);
        assert_eq!(&schema.data[..], FILE_DESCRIPTOR_SET);
    }
    let step_channel = summary
        .channels
        .values()
        .find(|c| c.topic == "/demo/step")
        .unwrap();
    let schema = step_channel.schema.as_ref().unwrap();
    assert_eq!(schema.name, "rtexpo.DemoStep");
    assert_eq!(schema.name, DemoStep::full_name());

    let fds = prost_types::FileDescriptorSet::decode(&schema.data[..]).unwrap();
    let file = fds
        .file
        .iter()
        .find(|f| f.package() == "rtexpo")
        .expect("rtexpo file");
    assert_eq!(file.syntax(), "proto3");
    let demo = file
        .message_type
        .iter()
        .find(|m| m.name() == "DemoStep")
        .expect("DemoStep in the descriptor set");
    let fields: Vec<(&str, i32)> = demo.field.iter().map(|f| (f.name(), f.number())).collect();
    assert_eq!(
        fields,
        [
            ("episode", 1),
            ("step", 2),
            ("policy_obs", 3),
            ("critic_obs", 4),
            ("action", 5),
            ("reward", 6),
            ("terminated", 7),
            ("truncated", 8),
            ("success", 9),
            ("intended_action", 10),
        ]
    );
    for name in ["EpisodeEnd", "Scalar", "RunInfo"] {
        assert!(file.message_type.iter().any(|m| m.name() == name), "{name}");
    }
}

#[test]
fn now_ns_is_epoch_based_and_monotonic() {
    let a = now_ns();
    let b = now_ns();
    assert!(b >= a);
    // After 2020-01-01 and before 2100-01-01.
    assert!(a > 1_577_836_800_000_000_000 && a < 4_102_444_800_000_000_000);
}

#[test]
fn writer_is_send() {
    fn send<T: Send>() {}
    send::<LogWriter>();
}
