//! Property tests: no input makes any decoder or the emulator panic, and codecs round-trip.

use nxt_bridge::emulator::{BrickConfig, EmulatedBrick};
use nxt_bridge::lcp::commands::*;
use nxt_bridge::lcp::framing::{encode_frame, Feed, FrameDecoder, MAX_FRAME};
use nxt_bridge::lcp::{
    self, LcpCommand, OutputMode, OutputPort, RegulationMode, ReplyMode, RunState, MAX_TELEGRAM,
};
use proptest::prelude::*;

fn any_port() -> impl Strategy<Value = OutputPort> {
    prop_oneof![
        Just(OutputPort::A),
        Just(OutputPort::B),
        Just(OutputPort::C),
        Just(OutputPort::All)
    ]
}

prop_compose! {
    fn any_set_output_state()(
        port in any_port(),
        power in any::<i8>(),
        mode in any::<u8>(),
        regulation in any::<u8>(),
        turn_ratio in any::<i8>(),
        run_state in any::<u8>(),
        tacho_limit in any::<u32>(),
    ) -> SetOutputState {
        SetOutputState {
            port,
            power,
            mode: OutputMode::from_bits_retain(mode),
            regulation: RegulationMode::from_byte(regulation),
            turn_ratio,
            run_state: RunState::from_byte(run_state),
            tacho_limit,
        }
    }
}

/// Decoding arbitrary bytes as a reply to `C` returns, never panics; success implies the
/// exact layout.
fn check_reply_decoder<C: LcpCommand>(bytes: &[u8]) {
    if lcp::decode_reply::<C>(bytes).is_ok() {
        assert_eq!(bytes.len(), 3 + C::REPLY_LEN);
        assert_eq!(&bytes[..3], &[0x02, C::OPCODE, 0x00]);
    }
    let _ = C::decode_reply(bytes);
    let _ = C::decode_body(bytes);
    let _ = lcp::decode_request_body::<C>(bytes);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn reply_decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..80)) {
        check_reply_decoder::<SetOutputState>(&bytes);
        check_reply_decoder::<GetOutputState>(&bytes);
        check_reply_decoder::<ResetMotorPosition>(&bytes);
        check_reply_decoder::<KeepAlive>(&bytes);
        check_reply_decoder::<GetBatteryLevel>(&bytes);
        check_reply_decoder::<PlayTone>(&bytes);
        check_reply_decoder::<GetFirmwareVersion>(&bytes);
        check_reply_decoder::<GetDeviceInfo>(&bytes);
        let _ = lcp::parse_request(&bytes);
    }

    #[test]
    fn replies_with_valid_header_never_panic(
        opcode in prop_oneof![Just(0x04u8), Just(0x06), Just(0x0A), Just(0x0D), Just(0x0B),
                              Just(0x03), Just(0x88), Just(0x9B), any::<u8>()],
        status in prop_oneof![Just(0u8), any::<u8>()],
        payload in proptest::collection::vec(any::<u8>(), 0..40),
    ) {
        // Biased towards well-formed headers so the payload decoders are really exercised.
        let mut bytes = vec![0x02, opcode, status];
        bytes.extend(payload);
        check_reply_decoder::<GetOutputState>(&bytes);
        check_reply_decoder::<GetDeviceInfo>(&bytes);
        check_reply_decoder::<KeepAlive>(&bytes);
        check_reply_decoder::<GetFirmwareVersion>(&bytes);
    }

    #[test]
    fn set_output_state_round_trips(cmd in any_set_output_state(), with_reply in any::<bool>()) {
        let mode = if with_reply { ReplyMode::Required } else { ReplyMode::None };
        let telegram = lcp::encode_request(&cmd, mode).expect("fits");
        prop_assert_eq!(telegram.len(), 12);
        let header = lcp::parse_request(&telegram).expect("parses");
        prop_assert_eq!(header.reply, mode);
        prop_assert_eq!(lcp::decode_request_body::<SetOutputState>(header.body), Ok(cmd));
    }

    #[test]
    fn output_state_round_trips(
        port in prop_oneof![Just(OutputPort::A), Just(OutputPort::B), Just(OutputPort::C)],
        power in any::<i8>(), mode in any::<u8>(), regulation in any::<u8>(),
        turn_ratio in any::<i8>(), run_state in any::<u8>(), tacho_limit in any::<u32>(),
        tacho_count in any::<i32>(), block_tacho_count in any::<i32>(),
        rotation_count in any::<i32>(),
    ) {
        let state = OutputState {
            port, power, mode: OutputMode::from_bits_retain(mode),
            regulation: RegulationMode::from_byte(regulation), turn_ratio,
            run_state: RunState::from_byte(run_state), tacho_limit, tacho_count,
            block_tacho_count, rotation_count,
        };
        let mut telegram = Vec::new();
        lcp::encode_reply::<GetOutputState>(Ok(&state), &mut telegram);
        prop_assert_eq!(telegram.len(), 25);
        prop_assert_eq!(lcp::decode_reply::<GetOutputState>(&telegram), Ok(state));
    }

    #[test]
    fn frame_decoder_never_panics_and_bounds_output(
        bytes in proptest::collection::vec(any::<u8>(), 0..400),
        chunk in 1usize..70,
    ) {
        let mut decoder = FrameDecoder::new();
        for piece in bytes.chunks(chunk) {
            let mut input = piece;
            loop {
                match decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Telegram { telegram, remaining } => {
                        prop_assert!(!telegram.is_empty() && telegram.len() <= MAX_TELEGRAM);
                        prop_assert!(remaining.len() < input.len() || remaining.is_empty());
                        input = remaining;
                    }
                    Feed::Error { remaining, .. } => input = remaining,
                }
            }
            prop_assert!(decoder.buffered() < MAX_FRAME);
        }
    }

    #[test]
    fn framed_telegrams_survive_any_chunking(
        telegrams in proptest::collection::vec(
            (prop_oneof![Just(0x00u8), Just(0x80), Just(0x01), Just(0x81), Just(0x02)],
             proptest::collection::vec(any::<u8>(), 0..63)),
            1..12),
        chunk in 1usize..70,
    ) {
        let telegrams: Vec<Vec<u8>> = telegrams
            .into_iter()
            .map(|(kind, rest)| std::iter::once(kind).chain(rest).collect())
            .collect();
        let mut stream = Vec::new();
        for t in &telegrams {
            encode_frame(t, &mut stream).expect("fits");
        }
        let mut decoder = FrameDecoder::new();
        let mut got = Vec::new();
        for piece in stream.chunks(chunk) {
            let mut input = piece;
            loop {
                match decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Telegram { telegram, remaining } => {
                        got.push(telegram.to_vec());
                        input = remaining;
                    }
                    Feed::Error { error, .. } => {
                        return Err(TestCaseError::fail(format!("error {error} in a clean stream")));
                    }
                }
            }
        }
        prop_assert_eq!(got, telegrams);
    }

    #[test]
    fn emulator_never_panics_and_replies_are_well_formed(
        telegrams in proptest::collection::vec(
            proptest::collection::vec(any::<u8>(), 0..70), 1..40),
        steps in proptest::collection::vec(0u64..2_000_000, 1..40),
        blocked in any::<u8>(),
    ) {
        let mut brick = EmulatedBrick::new(BrickConfig::default(), 0);
        let mut now = 0u64;
        for (i, telegram) in telegrams.iter().enumerate() {
            now += steps.get(i % steps.len()).copied().unwrap_or(0);
            let port = nxt_bridge::lcp::MotorPort::ALL[i % 3];
            brick.set_blocked(port, blocked & (1 << (i % 8)) != 0);
            if let Some(reply) = brick.handle(telegram, now) {
                prop_assert!(reply.len() >= 3 && reply.len() <= MAX_TELEGRAM);
                prop_assert_eq!(reply[0], 0x02);
                prop_assert_eq!(reply[1], telegram[1]);
                // Only reply-requested telegrams are answered.
                prop_assert!(telegram[0] == 0x00 || telegram[0] == 0x01);
            }
        }
        let _ = brick.take_angle_deltas_udeg();
    }

    #[test]
    fn emulator_accepts_every_valid_set_output_state(
        cmds in proptest::collection::vec(any_set_output_state(), 1..20),
        dt in 0u64..500_000,
    ) {
        // Extreme powers, limits and unknown run states must neither panic nor be rejected.
        let mut brick = EmulatedBrick::new(BrickConfig::default(), 0);
        for (i, cmd) in cmds.iter().enumerate() {
            let telegram = lcp::encode_request(cmd, ReplyMode::Required).expect("fits");
            let reply = brick.handle(&telegram, i as u64 * dt);
            prop_assert_eq!(reply, Some(vec![0x02, 0x04, 0x00]));
        }
        brick.advance_to(u64::MAX);
    }

    #[test]
    fn advancing_in_pieces_equals_advancing_at_once(
        cmds in proptest::collection::vec((any_set_output_state(), 0u64..300_000), 1..15),
        cuts in proptest::collection::vec(0u64..300_000, 0..30),
    ) {
        // A physics engine may advance the brick at any instants it likes; the motors must end
        // up exactly where a brick advanced only at command times ends up.
        use nxt_bridge::lcp::MotorPort;
        let mut coarse = EmulatedBrick::new(BrickConfig::default(), 0);
        let mut fine = EmulatedBrick::new(BrickConfig::default(), 0);
        let mut now = 0;
        for (i, (cmd, gap)) in cmds.iter().enumerate() {
            let telegram = lcp::encode_request(cmd, ReplyMode::None).expect("fits");
            for cut in cuts.iter().skip(i * 2).take(2) {
                fine.advance_to(now + cut % gap.max(&1));
                if let Some(at) = fine.next_event_us() {
                    fine.advance_to(at.min(now + gap));
                }
            }
            now += gap;
            coarse.handle(&telegram, now);
            fine.handle(&telegram, now);
        }
        coarse.advance_to(now + 1_000_000);
        fine.advance_to(now + 1_000_000);
        for port in MotorPort::ALL {
            prop_assert_eq!(coarse.output_state(port), fine.output_state(port));
            prop_assert_eq!(coarse.shaft_angle_udeg(port), fine.shaft_angle_udeg(port));
        }
    }
}
