// Host-side test of MagellanLink against the Python implementation (services/gateway/protocol.py).
//
//   test_link vectors FILE   check every line of firmware/test/vectors.txt: encode, decode, every bit flip refused
//   test_link encode         stdin lines "TYPE SEQ PAYLOAD_HEX" -> stdout frame hex (for the Python cross-check)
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
  if (argc == 2 && strcmp(argv[1], "decode") == 0) return decode_lines();
  fprintf(stderr, "usage: test_link vectors FILE | encode | decode\n");
  return 2;
}
