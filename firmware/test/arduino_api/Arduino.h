// Declarations of the part of the Arduino core API the sketches use, so the host's g++ can type-check
// them (`g++ -fsyntax-only`, tests/unit/test_firmware.py). Nothing is implemented here and nothing runs:
// the sketches are built for the boards with the Arduino toolchain (firmware/README.md).
#ifndef MAGELLAN_ARDUINO_API_H
#define MAGELLAN_ARDUINO_API_H
#include <stddef.h>
#include <stdint.h>

#define HIGH 0x1
#define LOW 0x0
#define INPUT 0x0
#define OUTPUT 0x1
#define INPUT_PULLUP 0x2
#define RISING 3
enum : uint8_t { A0 = 54, A1, A2, A3, A4, A5, A6, A7, A8, A9, A10 };

template <typename T, typename L, typename H>
T constrain(T x, L low, H high) { return x < low ? low : (x > high ? high : x); }

void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t value);
int digitalRead(uint8_t pin);
int analogRead(uint8_t pin);
void analogWrite(uint8_t pin, int value);
unsigned long millis();
unsigned long micros();
void noInterrupts();
void interrupts();
uint8_t digitalPinToInterrupt(uint8_t pin);
void attachInterrupt(uint8_t interrupt, void (*handler)(), int mode);

struct HardwareSerial {
  void begin(unsigned long baud);
  int available();
  int availableForWrite();
  int read();
  size_t write(const uint8_t* data, size_t length);
};
extern HardwareSerial Serial;

void setup();
void loop();
#endif
