// Host-side test of MagellanLink against the Python implementation (services/executive/protocol.py).
//
//   test_link vectors FILE   check every line of firmware/test/vectors.txt: encode, decode, every bit flip refused
//   test_link encode         stdin lines "TYPE SEQ PAYLOAD_HEX" -> stdout frame hex (for the Python cross-check)
//   test_link session        BoardSession against a scripted host: announce, handshake, heartbeats, duplicates,
//                            host silence, a new HELLO after a reboot of the host
//   test_link decode         stdin lines of stream hex -> stdout "TYPE SEQ PAYLOAD_HEX" per accepted frame, then
//                            "counts BAD_COBS BAD_LENGTH BAD_CRC TOO_LONG"
// Built and run by tests/unit/test_gateway_protocol.py with the host's g++.
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <string>
#include <vector>

#include "MagellanLink.h"

namespace {

std::vector<uint8_t> from_hex(const std::string& hex) {
  std::vector<uint8_t> out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) out.push_back(static_cast<uint8_t>(strtoul(hex.substr(i, 2).c_str(), 0, 16)));
  return out;
}

std::string to_hex(const uint8_t* data, size_t n) {
  static const char digits[] = "0123456789abcdef";
  std::string out;
  for (size_t i = 0; i < n; ++i) {
    out += digits[data[i] >> 4];
    out += digits[data[i] & 15];
  }
  return out;
}

bool read_line(FILE* in, std::string& line) {
  line.clear();
  int c;
  while ((c = fgetc(in)) != EOF && c != '\n') line += static_cast<char>(c);
  return c != EOF || !line.empty();
}

int check_vectors(const char* path) {
  FILE* in = fopen(path, "r");
  if (!in) {
    fprintf(stderr, "cannot open %s\n", path);
    return 2;
  }
  std::string line;
  int checked = 0, failures = 0;
  while (read_line(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    char type_hex[8], payload_hex[512], frame_hex[512];
    unsigned seq = 0;
    if (sscanf(line.c_str(), "%7s %u %511s %511s", type_hex, &seq, payload_hex, frame_hex) != 4) {
      fprintf(stderr, "bad vector line: %s\n", line.c_str());
      return 2;
    }
    uint8_t type = static_cast<uint8_t>(strtoul(type_hex, 0, 16));
    std::vector<uint8_t> payload = from_hex(payload_hex), expected = from_hex(frame_hex);
    uint8_t wire[ml::MAX_WIRE];
    size_t n = ml::encode_frame(type, static_cast<uint16_t>(seq), payload.data(), payload.size(), wire);
    if (n != expected.size() || memcmp(wire, expected.data(), n) != 0) {
      fprintf(stderr, "encode mismatch: %s\n  got %s\n", line.c_str(), to_hex(wire, n).c_str());
      ++failures;
    }
    ml::Frame frame;
    if (ml::decode_frame(expected.data(), expected.size() - 1, frame) != ml::OK || frame.type != type ||
        frame.seq != seq || frame.length != payload.size() || memcmp(frame.payload, payload.data(), payload.size())) {
      fprintf(stderr, "decode mismatch: %s\n", line.c_str());
      ++failures;
    }
    // every single-bit error in the stuffed bytes is refused (or turns the frame into something that is not one)
    for (size_t byte = 0; byte + 1 < expected.size(); ++byte) {
      for (int bit = 0; bit < 8; ++bit) {
        std::vector<uint8_t> bad(expected.begin(), expected.end() - 1);
        bad[byte] ^= static_cast<uint8_t>(1u << bit);
        ml::Receiver receiver;
        bool accepted = false;
        for (size_t i = 0; i < bad.size(); ++i) accepted |= receiver.feed(bad[i]);
        accepted |= receiver.feed(0);
        if (accepted) {
          fprintf(stderr, "accepted a corrupt frame: %s, byte %zu bit %d\n", line.c_str(), byte, bit);
          ++failures;
        }
      }
    }
    ++checked;
  }
  fclose(in);
  printf("%d vectors checked, %d failures\n", checked, failures);
  return failures == 0 && checked > 0 ? 0 : 1;
}

std::vector<ml::Frame> sent;  // what the board under test wrote, decoded

void capture(const uint8_t* wire, size_t n) {
  ml::Receiver receiver;
  for (size_t i = 0; i < n; ++i) {
    if (receiver.feed(wire[i])) sent.push_back(receiver.frame);
  }
}

ml::Frame host_frame(uint8_t type, uint16_t seq, const uint8_t* payload, uint8_t length) {
  ml::Frame f;
  f.type = type;
  f.seq = seq;
  f.length = length;
  if (length) memcpy(f.payload, payload, length);
  return f;
}

int check_session() {
  int failures = 0;
#define EXPECT(cond)                                    \
  do {                                                  \
    if (!(cond)) {                                      \
      fprintf(stderr, "session: failed %s\n", #cond); \
      ++failures;                                       \
    }                                                   \
  } while (0)
  ml::BoardSession session(ml::SENSOR_BOARD, 1, 2, capture);
  EXPECT(!session.tick(0));  // not connected: announces
  EXPECT(sent.size() == 1 && sent[0].type == ml::HELLO && sent[0].payload[1] == ml::SENSOR_BOARD);
  session.tick(100);
  EXPECT(sent.size() == 1);  // no second HELLO before 500 ms
  session.tick(500);
  EXPECT(sent.size() == 2 && sent[1].type == ml::HELLO && sent[1].seq == 1);
  uint8_t wrong[4] = {9, ml::HOST, 0, 0};
  EXPECT(!session.accept(host_frame(ml::HELLO, 0, wrong, 4), 510) && !session.connected());  // other version
  uint8_t hello[4] = {ml::PROTOCOL_VERSION, ml::HOST, 0, 0};
  EXPECT(!session.accept(host_frame(ml::HELLO, 7, hello, 4), 520) && session.connected());
  EXPECT(sent.size() == 3 && sent.back().type == ml::HELLO);  // answered once
  uint8_t light[1] = {ml::LIGHT_SLOW_BLINK};
  EXPECT(session.accept(host_frame(ml::LIGHT, 8, light, 1), 530));
  EXPECT(!session.accept(host_frame(ml::LIGHT, 8, light, 1), 540));  // duplicate
  EXPECT(!session.accept(host_frame(ml::LIGHT, 6, light, 1), 545));  // older
  uint8_t beat[4] = {0, 0, 0, 0};
  EXPECT(!session.accept(host_frame(ml::HEARTBEAT, 9, beat, 4), 550));  // the session's business
  EXPECT(session.tick(560) && sent.back().type == ml::HEARTBEAT);
  size_t before = sent.size();
  session.tick(600);
  EXPECT(sent.size() == before);  // next heartbeat only 100 ms later
  session.tick(660);
  EXPECT(sent.size() == before + 1 && sent.back().type == ml::HEARTBEAT);
  EXPECT(!session.tick(1100) && !session.connected());  // 550 ms of host silence
  EXPECT(sent.back().type == ml::HELLO);  // announcing again
  EXPECT(!session.accept(host_frame(ml::HELLO, 0, hello, 4), 1200) && session.connected());
  EXPECT(session.accept(host_frame(ml::LIGHT, 1, light, 1), 1210));  // the host restarted its numbering
  for (size_t i = 1; i < sent.size(); ++i) EXPECT(sent[i].seq == static_cast<uint16_t>(sent[i - 1].seq + 1));
#undef EXPECT
  printf("session checked, %d failures\n", failures);
  return failures == 0 ? 0 : 1;
}

int encode_lines() {
  std::string line;
  while (read_line(stdin, line)) {
    char type_hex[8], payload_hex[512] = "";
    unsigned seq = 0;
    int fields = sscanf(line.c_str(), "%7s %u %511s", type_hex, &seq, payload_hex);
    if (fields < 2) continue;
    std::vector<uint8_t> payload = from_hex(fields == 3 ? payload_hex : "");
    uint8_t wire[ml::MAX_WIRE];
    size_t n = ml::encode_frame(static_cast<uint8_t>(strtoul(type_hex, 0, 16)), static_cast<uint16_t>(seq),
                                payload.data(), payload.size(), wire);
    printf("%s\n", n ? to_hex(wire, n).c_str() : "too-long");
  }
  return 0;
}

int decode_lines() {
  ml::Receiver receiver;
  std::string line;
  while (read_line(stdin, line)) {
    std::vector<uint8_t> bytes = from_hex(line);
    for (size_t i = 0; i < bytes.size(); ++i) {
      if (receiver.feed(bytes[i])) {
        const ml::Frame& f = receiver.frame;
        printf("%02x %u %s\n", f.type, f.seq, to_hex(f.payload, f.length).c_str());
      }
    }
  }
  printf("counts %u %u %u %u\n", receiver.bad_cobs, receiver.bad_length, receiver.bad_crc, receiver.too_long);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 3 && strcmp(argv[1], "vectors") == 0) return check_vectors(argv[2]);
  if (argc == 2 && strcmp(argv[1], "encode") == 0) return encode_lines();
  if (argc == 2 && strcmp(argv[1], "session") == 0) return check_session();
  if (argc == 2 && strcmp(argv[1], "decode") == 0) return decode_lines();
  fprintf(stderr, "usage: test_link vectors FILE | session | encode | decode\n");
  return 2;
}
