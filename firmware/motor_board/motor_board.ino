// Magellan motor board (Arduino Mega 2560): two motor drivers, two quadrature encoders, the front contact bar.
//
// Speaks MagellanLink (docs/protocol.md) on the USB serial port at 115200 baud:
//   - announces HELLO (protocol 1, role MOTOR_BOARD) every 500 ms until the host says HELLO;
//   - then every 10 ms an ODOMETRY frame (micros(), cumulative ticks left/right, contact bar);
//   - applies each MOTOR frame (millivolts per side) as PWM duty on the drivers;
//   - its own watchdog: no MOTOR frame for 300 ms, or no frame at all from the host for 500 ms, and both
//     motors are switched off; the link drops back to announcing after host silence.
// The speed loop (MRAC) runs on the host (services/executive); this board only applies voltages.
#include <Arduino.h>
#include <MagellanLink.h>

namespace {

// Pins (Mega 2560: external interrupts on 2, 3, 18, 19).
const uint8_t ENC_LEFT_A = 2, ENC_LEFT_B = 4, ENC_RIGHT_A = 3, ENC_RIGHT_B = 5;
const uint8_t PWM_LEFT = 9, DIR_LEFT = 8, PWM_RIGHT = 10, DIR_RIGHT = 11;
const uint8_t CONTACT_BAR = 22;  // to ground when pressed, internal pull-up
const uint8_t FIRMWARE_MAJOR = 1, FIRMWARE_MINOR = 0;

const uint32_t ODOMETRY_PERIOD_US = 10000;
const uint32_t MOTOR_WATCHDOG_MS = 300;
const int32_t SUPPLY_MV = 12000;

void write_serial(const uint8_t* wire, size_t n) {
  if (Serial.availableForWrite() >= static_cast<int>(n)) Serial.write(wire, n);  // never block the loop
}

volatile int32_t left_ticks = 0, right_ticks = 0;
ml::Receiver receiver;
ml::BoardSession session(ml::MOTOR_BOARD, FIRMWARE_MAJOR, FIRMWARE_MINOR, write_serial);
uint32_t last_motor_ms = 0, next_odometry_us = 0;

void on_left() { left_ticks += digitalRead(ENC_LEFT_B) ? -1 : 1; }
void on_right() { right_ticks += digitalRead(ENC_RIGHT_B) ? 1 : -1; }  // mirrored mounting

void drive(uint8_t pwm_pin, uint8_t dir_pin, int16_t millivolts) {
  int32_t mv = constrain(static_cast<int32_t>(millivolts), -SUPPLY_MV, SUPPLY_MV);
  digitalWrite(dir_pin, mv < 0 ? HIGH : LOW);
  analogWrite(pwm_pin, static_cast<int>((mv < 0 ? -mv : mv) * 255 / SUPPLY_MV));
}

void motors_off() {
  drive(PWM_LEFT, DIR_LEFT, 0);
  drive(PWM_RIGHT, DIR_RIGHT, 0);
}

void handle(const ml::Frame& f, uint32_t now_ms) {
  if (!session.accept(f, now_ms)) return;
  if (f.type == ml::MOTOR && f.length == 4) {
    drive(PWM_LEFT, DIR_LEFT, ml::get_i16(f.payload));
    drive(PWM_RIGHT, DIR_RIGHT, ml::get_i16(f.payload + 2));
    last_motor_ms = now_ms;
  }
}

}  // namespace

void setup() {
  pinMode(ENC_LEFT_A, INPUT_PULLUP);
  pinMode(ENC_LEFT_B, INPUT_PULLUP);
  pinMode(ENC_RIGHT_A, INPUT_PULLUP);
  pinMode(ENC_RIGHT_B, INPUT_PULLUP);
  pinMode(CONTACT_BAR, INPUT_PULLUP);
  pinMode(PWM_LEFT, OUTPUT);
  pinMode(DIR_LEFT, OUTPUT);
  pinMode(PWM_RIGHT, OUTPUT);
  pinMode(DIR_RIGHT, OUTPUT);
  motors_off();
  attachInterrupt(digitalPinToInterrupt(ENC_LEFT_A), on_left, RISING);
  attachInterrupt(digitalPinToInterrupt(ENC_RIGHT_A), on_right, RISING);
  Serial.begin(115200);
  next_odometry_us = micros();
}

void loop() {
  uint32_t now_ms = millis();
  while (Serial.available() > 0) {
    if (receiver.feed(static_cast<uint8_t>(Serial.read()))) handle(receiver.frame, now_ms);
  }
  bool connected = session.tick(now_ms);
  if (!connected || now_ms - last_motor_ms > MOTOR_WATCHDOG_MS) motors_off();
  if (!connected) return;
  uint32_t now_us = micros();
  if (static_cast<int32_t>(now_us - next_odometry_us) >= 0) {
    next_odometry_us += ODOMETRY_PERIOD_US;
    noInterrupts();
    int32_t left = left_ticks, right = right_ticks;
    interrupts();
    uint8_t p[13];
    ml::put_u32(p, now_us);
    ml::put_i32(p + 4, left);
    ml::put_i32(p + 8, right);
    p[12] = digitalRead(CONTACT_BAR) == LOW ? 1 : 0;
    session.send(ml::ODOMETRY, p, sizeof p);
  }
}
