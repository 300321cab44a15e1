//! The codec against hostile input: every message round-trips, and random, mutated, truncated,
//! oversized and wrong-version bytes give a typed error — never a panic or a huge allocation.

use orla_proto::*;
use rand::{Rng, SeedableRng};

fn graph(nodes: u16) -> SymbolicGraph {
    SymbolicGraph {
        num_nodes: nodes,
        feature_dim: 7,
        features: (0..nodes as usize * 7).map(|i| i as f32 * 0.25 - 1.0).collect(),
    }
}

fn chunk() -> ExperienceChunk {
    ExperienceChunk {
        actor_id: 3,
        instance: 1,
        env_spec: "column-balls:balls=2".into(),
        weights_version: 17,
        seq: 5,
        frames: 1234,
        transitions: (0..4)
            .map(|i| Transition {
                obs: Observation::Graph(graph(3)),
                action: i % 3,
                reward: [0.0, 1.0, -1.0, 0.0][i as usize],
                terminated: i == 3,
                truncated: false,
                next_obs: Observation::Graph(graph(3)),
            })
            .chain(std::iter::once(Transition {
                obs: Observation::Pixels {
                    width: 16,
                    height: 16,
                    channels: 3,
                    data: vec![7; 768],
                },
                action: 1,
                reward: 0.5,
                terminated: false,
                truncated: true,
                next_obs: Observation::Pixels {
                    width: 16,
                    height: 16,
                    channels: 3,
                    data: vec![9; 768],
                },
            }))
            .collect(),
        episode_returns: vec![3.0, -21.0],
    }
}

/// One valid encoding of every message type.
fn samples() -> Vec<(MessageKind, Vec<u8>)> {
    vec![
        (
            MessageKind::FrameBatch,
            encode(&FrameBatch {
                request_id: 9,
                width: 16,
                height: 16,
                count: 2,
                pixels: (0..16 * 16 * 3 * 2).map(|i| i as u8).collect(),
            })
            .unwrap(),
        ),
        (
            MessageKind::DetectionBatch,
            encode(&DetectionBatch {
                request_id: 9,
                frames: vec![
                    vec![Detection {
                        center: [3.0, 4.0],
                        bbox: [1.0, 2.0, 5.0, 6.0],
                        type_id: 1,
                        score: 0.9,
                    }],
                    vec![],
                ],
            })
            .unwrap(),
        ),
        (MessageKind::SymbolicGraph, encode(&graph(5)).unwrap()),
        (MessageKind::ExperienceChunk, encode(&chunk()).unwrap()),
        (
            MessageKind::Weights,
            encode(&Weights {
                incarnation: 1,
                version: 4,
                model: "gat-dueling".into(),
                frames: 1_000,
                episodes: 7,
                epsilon: 0.5,
                last: false,
                safetensors: vec![1, 0, 0, 0, 0, 0, 0, 0, b'{'],
            })
            .unwrap(),
        ),
        (
            MessageKind::EvalResult,
            encode(&EvalResult {
                env_spec: "column-balls:balls=4,columns=random".into(),
                frames_seen: 10_000,
                weights_version: 3,
                returns: vec![1.0, 2.5],
            })
            .unwrap(),
        ),
        (
            MessageKind::Metrics,
            encode(&Metrics {
                role: Role::Learner,
                id: 0,
                frames: 99,
                values: vec![("losses/td".into(), 0.25), ("charts/epsilon".into(), 1.0)],
            })
            .unwrap(),
        ),
        (
            MessageKind::Heartbeat,
            encode(&Heartbeat {
                role: Role::Actor,
                id: 2,
                seq: 8,
                unix_ms: 1_700_000_000_000,
            })
            .unwrap(),
        ),
        (
            MessageKind::Credit,
            encode(&Credit {
                incarnation: 1,
                seq: 3,
                frames_allowed: 5_000,
                frames_ingested: 4_200,
                actors: 2,
                per_actor: vec![(0, 2_000), (7, 2_200)],
                done: false,
            })
            .unwrap(),
        ),
    ]
}

/// Decode `bytes` as every message type; any outcome but a panic is fine, and a success must
/// re-encode (it validated).
fn decode_all(bytes: &[u8]) -> usize {
    fn one<M: Message>(bytes: &[u8]) -> usize {
        match decode::<M>(bytes) {
            Ok(m) => {
                encode(&m).expect("a decoded message re-encodes");
                1
            }
            Err(_) => 0,
        }
    }
    one::<FrameBatch>(bytes)
        + one::<DetectionBatch>(bytes)
        + one::<SymbolicGraph>(bytes)
        + one::<ExperienceChunk>(bytes)
        + one::<Weights>(bytes)
        + one::<EvalResult>(bytes)
        + one::<Metrics>(bytes)
        + one::<Heartbeat>(bytes)
        + one::<Credit>(bytes)
}

#[test]
fn every_message_round_trips() {
    let c = chunk();
    assert_eq!(decode::<ExperienceChunk>(&encode(&c).unwrap()).unwrap(), c);
    let g = graph(6);
    assert_eq!(decode::<SymbolicGraph>(&encode(&g).unwrap()).unwrap(), g);
    for (kind, bytes) in samples() {
        assert_eq!(codec::peek_kind(&bytes).unwrap(), kind);
        assert_eq!(decode_all(&bytes), 1, "{kind:?} decodes as exactly its own type");
    }
}

#[test]
fn wrong_kind_version_magic_and_reserved_are_named() {
    let bytes = encode(&graph(2)).unwrap();
    assert!(matches!(
        decode::<Weights>(&bytes),
        Err(CodecError::WrongKind {
            expected: MessageKind::Weights,
            ..
        })
    ));
    let mut v = bytes.clone();
    v[4..6].copy_from_slice(&(SCHEMA_VERSION + 1).to_le_bytes());
    let e = decode::<SymbolicGraph>(&v).unwrap_err();
    assert_eq!(
        e,
        CodecError::WrongVersion {
            found: SCHEMA_VERSION + 1,
            expected: SCHEMA_VERSION
        }
    );
    let mut v = bytes.clone();
    v[0] = b'X';
    assert!(matches!(decode::<SymbolicGraph>(&v), Err(CodecError::BadMagic { .. })));
    let mut v = bytes.clone();
    v[7] = 1;
    assert_eq!(decode::<SymbolicGraph>(&v), Err(CodecError::Reserved(1)));
    let mut v = bytes;
    v[6] = 200;
    assert_eq!(codec::peek_kind(&v), Err(CodecError::UnknownKind(200)));
}

#[test]
fn every_truncation_is_an_error() {
    for (kind, bytes) in samples() {
        for cut in 0..bytes.len() {
            assert!(decode_all(&bytes[..cut]) == 0, "{kind:?} cut at {cut} decoded");
        }
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(decode_all(&long), 0, "{kind:?} with a trailing byte decoded");
    }
}

#[test]
fn invariants_are_checked_on_decode_and_encode() {
    let bad = SymbolicGraph {
        num_nodes: 2,
        feature_dim: 7,
        features: vec![0.0; 13],
    };
    let e = encode(&bad).unwrap_err();
    assert!(e.to_string().contains("features has 13 values"), "{e}");
    let nan = SymbolicGraph {
        num_nodes: 1,
        feature_dim: 1,
        features: vec![f32::NAN],
    };
    assert!(matches!(encode(&nan), Err(CodecError::Encode { .. })));
    // Bypass encode's check: hand-build a body that breaks the invariant and decode it.
    let mut bytes = encode(&graph(1)).unwrap();
    let last = bytes.len() - 4;
    bytes[last..].copy_from_slice(&f32::INFINITY.to_le_bytes());
    reseal(&mut bytes);
    let e = decode::<SymbolicGraph>(&bytes).unwrap_err();
    assert!(
        matches!(&e, CodecError::Invalid { reason, .. } if reason.contains("not finite")),
        "{e}"
    );
    let batch = FrameBatch {
        request_id: 0,
        width: 2000,
        height: 16,
        count: 0,
        pixels: vec![],
    };
    assert!(encode(&batch).unwrap_err().to_string().contains("width is 2000"));
}

#[test]
fn oversized_input_and_huge_length_prefixes_are_refused_without_allocating() {
    let big = vec![0u8; MAX_MESSAGE_BYTES + 1];
    assert!(matches!(decode::<FrameBatch>(&big), Err(CodecError::Oversized { .. })));
    // A FrameBatch whose pixel vector claims 2^60 bytes: varint 0xFF marker then a u64.
    let mut v = encode(&FrameBatch {
        request_id: 0,
        width: 16,
        height: 16,
        count: 0,
        pixels: vec![],
    })
    .unwrap();
    v.pop(); // the zero length of `pixels`
    v.push(0xFD); // bincode varint: u64 follows
    v.extend_from_slice(&(1u64 << 60).to_le_bytes());
    reseal(&mut v);
    let e = decode::<FrameBatch>(&v).unwrap_err();
    assert!(matches!(e, CodecError::Malformed { .. }), "{e}");
    // Encoding something over the limit is refused too.
    let huge = Weights {
        incarnation: 1,
        version: 1,
        model: "x".into(),
        frames: 0,
        episodes: 0,
        epsilon: 1.0,
        last: false,
        safetensors: vec![0; MAX_MESSAGE_BYTES],
    };
    assert!(encode(&huge).is_err());
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    let mut accepted = 0;
    for i in 0..20_000 {
        let len = rng.random_range(0..300);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if i % 2 == 0 && bytes.len() >= 12 {
            // Half of them with a valid header and checksum, so the body parser is exercised.
            bytes[..4].copy_from_slice(b"ORLA");
            bytes[4..6].copy_from_slice(&SCHEMA_VERSION.to_le_bytes());
            bytes[6] = rng.random_range(1..=9);
            bytes[7] = 0;
            reseal(&mut bytes);
        }
        accepted += decode_all(&bytes);
    }
    // Almost all garbage is refused; whatever passed was valid by construction (decode_all checked).
    assert!(accepted < 2_000, "{accepted} random inputs decoded");
}

#[test]
fn mutated_messages_never_panic() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(2);
    for (_, bytes) in samples() {
        for _ in 0..3_000 {
            let mut m = bytes.clone();
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..m.len());
                match rng.random_range(0..3) {
                    0 => m[i] ^= 1 << rng.random_range(0..8),
                    1 => m[i] = rng.random(),
                    _ => {
                        m.insert(i, rng.random());
                    }
                }
            }
            if rng.random() {
                // A body mutated behind a valid checksum reaches the parser and the invariants.
                reseal(&mut m);
            }
            decode_all(&m);
        }
    }
}

/// Decode `bytes` as the message type of `kind`, the message dropped.
fn decode_as(kind: MessageKind, bytes: &[u8]) -> Result<(), CodecError> {
    match kind {
        MessageKind::FrameBatch => decode::<FrameBatch>(bytes).map(drop),
        MessageKind::DetectionBatch => decode::<DetectionBatch>(bytes).map(drop),
        MessageKind::SymbolicGraph => decode::<SymbolicGraph>(bytes).map(drop),
        MessageKind::ExperienceChunk => decode::<ExperienceChunk>(bytes).map(drop),
        MessageKind::Weights => decode::<Weights>(bytes).map(drop),
        MessageKind::EvalResult => decode::<EvalResult>(bytes).map(drop),
        MessageKind::Metrics => decode::<Metrics>(bytes).map(drop),
        MessageKind::Heartbeat => decode::<Heartbeat>(bytes).map(drop),
        MessageKind::Credit => decode::<Credit>(bytes).map(drop),
    }
}

/// Rewrite the header's checksum for the (mutated) body, as a buggy or hostile peer would.
fn reseal(bytes: &mut [u8]) {
    if bytes.len() >= 12 {
        let crc = crc32fast::hash(&bytes[12..]);
        bytes[8..12].copy_from_slice(&crc.to_le_bytes());
    }
}

#[test]
fn a_corrupted_body_byte_is_refused_by_the_checksum_before_decoding() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
    for (kind, bytes) in samples() {
        // Every body byte, each changed once, and three bytes at random positions 200 times.
        let mut corruptions: Vec<Vec<usize>> = (12..bytes.len()).map(|i| vec![i]).collect();
        corruptions.extend((0..200).map(|_| (0..3).map(|_| rng.random_range(12..bytes.len())).collect()));
        for positions in corruptions {
            let mut m = bytes.clone();
            for &i in &positions {
                m[i] ^= rng.random_range(1..=255u8);
            }
            if m == bytes {
                continue; // two changes of one byte undid each other
            }
            let refused = matches!(decode_as(kind, &m), Err(CodecError::Checksum { .. }));
            assert!(
                refused,
                "{kind:?} with bytes {positions:?} changed was not refused by the checksum"
            );
        }
    }
}
