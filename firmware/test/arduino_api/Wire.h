// Declarations of the Arduino Wire (I2C) API the sensor board uses; see Arduino.h beside this file.
#ifndef MAGELLAN_WIRE_API_H
#define MAGELLAN_WIRE_API_H
#include <stdint.h>

struct TwoWire {
  void begin();
  void setClock(uint32_t hz);
  void beginTransmission(uint8_t address);
  size_t write(uint8_t value);
  uint8_t endTransmission(bool stop = true);
  uint8_t requestFrom(uint8_t address, uint8_t count);
  int read();
};
extern TwoWire Wire;
#endif
