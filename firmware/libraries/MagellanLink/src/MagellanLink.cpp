// MagellanLink: see MagellanLink.h.
#include "MagellanLink.h"

#include <string.h>

namespace ml {

uint32_t crc32(const uint8_t* data, size_t length) {
  // Bitwise: 8 shifts per byte, about 40 us for a 40-byte frame at 16 MHz, and no 1 KB table in RAM.
  uint32_t crc = 0xFFFFFFFFu;
  for (size_t i = 0; i < length; ++i) {
    crc ^= data[i];
    for (int bit = 0; bit < 8; ++bit) {
      crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
  }
  return crc ^ 0xFFFFFFFFu;
}

size_t cobs_encode(const uint8_t* in, size_t length, uint8_t* out) {
  size_t code_at = 0, write = 1;
  uint8_t code = 1;
  for (size_t i = 0; i < length; ++i) {
    if (in[i] == 0) {
      out[code_at] = code;
      code_at = write++;
      code = 1;
    } else {
      out[write++] = in[i];
      if (++code == 0xFF) {
        out[code_at] = code;
        code_at = write++;
        code = 1;
      }
    }
  }
  out[code_at] = code;
  return write;
}

size_t cobs_decode(const uint8_t* in, size_t length, uint8_t* out, size_t capacity) {
  size_t read = 0, write = 0;
  while (read < length) {
    uint8_t code = in[read++];
    if (code == 0 || read + code - 1 > length) return 0;
    for (uint8_t i = 1; i < code; ++i) {
      if (in[read] == 0 || write >= capacity) return 0;
      out[write++] = in[read++];
    }
    if (code != 0xFF && read < length) {
      if (write >= capacity) return 0;
      out[write++] = 0;
    }
  }
  return write;
}

size_t encode_frame(uint8_t type, uint16_t seq, const uint8_t* payload, size_t length, uint8_t* wire) {
  if (length > MAX_PAYLOAD) return 0;
  uint8_t raw[MAX_FRAME];
  raw[0] = type;
  put_u16(raw + 1, seq);
  if (length) memcpy(raw + HEADER_SIZE, payload, length);
  size_t body = HEADER_SIZE + length;
  put_u32(raw + body, crc32(raw, body));
  size_t n = cobs_encode(raw, body + CRC_SIZE, wire);
  wire[n] = 0;
  return n + 1;
}

Result decode_frame(const uint8_t* stuffed, size_t length, Frame& frame) {
  uint8_t raw[MAX_FRAME];
  if (length == 0) return BAD_COBS;
  size_t n = cobs_decode(stuffed, length, raw, sizeof raw);
  if (n == 0) return BAD_COBS;
  if (n < HEADER_SIZE + CRC_SIZE) return BAD_LENGTH;
  size_t body = n - CRC_SIZE;
  if (crc32(raw, body) != get_u32(raw + body)) return BAD_CRC;
  frame.type = raw[0];
  frame.seq = get_u16(raw + 1);
  frame.length = static_cast<uint8_t>(body - HEADER_SIZE);
  memcpy(frame.payload, raw + HEADER_SIZE, frame.length);
  return OK;
}

Receiver::Receiver() : bad_cobs(0), bad_length(0), bad_crc(0), too_long(0), used_(0), overflow_(false) {
  memset(&frame, 0, sizeof frame);
}

bool Receiver::feed(uint8_t byte) {
  if (byte != 0) {
    if (used_ < sizeof buffer_) {
      buffer_[used_++] = byte;
    } else {
      overflow_ = true;
    }
    return false;
  }
  size_t n = used_;
  bool overflowed = overflow_;
  used_ = 0;
  overflow_ = false;
  if (overflowed) {
    ++too_long;
    return false;
  }
  if (n == 0) return false;  // back-to-back delimiters
  switch (decode_frame(buffer_, n, frame)) {
    case OK:
      return true;
    case BAD_COBS:
      ++bad_cobs;
      break;
    case BAD_LENGTH:
      ++bad_length;
      break;
    case BAD_CRC:
      ++bad_crc;
      break;
  }
  return false;
}

SequenceCheck::SequenceCheck() : duplicate(0), out_of_order(0), lost(0), started_(false), last_(0) {}

void SequenceCheck::reset() { started_ = false; }

bool SequenceCheck::accept(uint16_t seq) {
  if (!started_) {
    started_ = true;
    last_ = seq;
    return true;
  }
  uint16_t step = static_cast<uint16_t>(seq - last_);
  if (step == 0) {
    ++duplicate;
    return false;
  }
  if (step >= 0x8000u) {
    ++out_of_order;
    return false;
  }
  lost = static_cast<uint16_t>(lost + step - 1);
  last_ = seq;
  return true;
}

BoardSession::BoardSession(Role role, uint8_t firmware_major, uint8_t firmware_minor, WriteFn write)
    : role_(role), major_(firmware_major), minor_(firmware_minor), write_(write), seq_(0), connected_(false),
      last_host_ms_(0), next_announce_ms_(0), next_beat_ms_(0) {}

void BoardSession::send(uint8_t type, const uint8_t* payload, size_t length) {
  uint8_t wire[MAX_WIRE];
  size_t n = encode_frame(type, seq_++, payload, length, wire);
  if (n) write_(wire, n);
}

void BoardSession::hello() {
  uint8_t p[4] = {PROTOCOL_VERSION, role_, major_, minor_};
  send(HELLO, p, sizeof p);
}

bool BoardSession::accept(const Frame& f, uint32_t now_ms) {
  last_host_ms_ = now_ms;
  if (f.type == HELLO && f.length == 4) {
    if (f.payload[0] == PROTOCOL_VERSION && f.payload[1] == HOST) {
      if (!connected_) hello();
      connected_ = true;
      host_.reset();
      host_.accept(f.seq);
    }
    return false;
  }
  if (!connected_ || !host_.accept(f.seq)) return false;
  return f.type != HEARTBEAT;
}

bool BoardSession::tick(uint32_t now_ms) {
  if (connected_ && now_ms - last_host_ms_ > HOST_SILENCE_MS) connected_ = false;
  if (!connected_) {
    if (static_cast<int32_t>(now_ms - next_announce_ms_) >= 0) {
      hello();
      next_announce_ms_ = now_ms + ANNOUNCE_PERIOD_MS;
    }
    return false;
  }
  if (static_cast<int32_t>(now_ms - next_beat_ms_) >= 0) {
    uint8_t p[4];
    put_u32(p, now_ms);
    send(HEARTBEAT, p, sizeof p);
    next_beat_ms_ = now_ms + HEARTBEAT_PERIOD_MS;
  }
  return true;
}

void put_u16(uint8_t* p, uint16_t v) {
  p[0] = static_cast<uint8_t>(v);
  p[1] = static_cast<uint8_t>(v >> 8);
}

void put_u32(uint8_t* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}

void put_f32(uint8_t* p, float v) {
  uint32_t bits;
  memcpy(&bits, &v, sizeof bits);  // IEEE 754 binary32 on AVR, ARM and x86 alike
  put_u32(p, bits);
}

uint16_t get_u16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }

uint32_t get_u32(const uint8_t* p) {
  return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) | (static_cast<uint32_t>(p[2]) << 16) |
         (static_cast<uint32_t>(p[3]) << 24);
}

}  // namespace ml
