${banner}
#ifndef BALBOT_CONTROLLER_H
#define BALBOT_CONTROLLER_H

#include <stdint.h>
#include "balbot_gains.h"

#ifdef __cplusplus
extern "C" {
#endif

#define BALBOT_MODE_DISARMED 0
#define BALBOT_MODE_ARMING 1
#define BALBOT_MODE_ARMED 2
#define BALBOT_FAULT_SENSOR 1u
#define BALBOT_FAULT_SENSOR_TIMEOUT 2u
#define BALBOT_FAULT_FALL 4u
#define BALBOT_FAULT_VBUS 8u
#define BALBOT_FAULT_ENCODER 16u

/* One sample of raw measurements and commands. */
typedef struct {
    int32_t enc_left;   /* cumulative rotor counts RELATIVE TO THE BODY, + = forward */
    int32_t enc_right;
    float acc[3];       /* accelerometer specific force, SENSOR axes x, y, z [m/s^2]
                           (mapped to the body by BALBOT_IMU_BODY_*; upright at rest the
                           body z axis reads +g) */
    float gyro[3];      /* gyroscope rate, SENSOR axes x, y, z [rad/s] */
    float v_bus;        /* measured bus voltage [V]; 0: not measured (nominal used) */
    float x_cmd;        /* position command [m], relative to the set-point origin */
    float v_cmd;        /* forward speed command [m/s]: moves the origin */
    float psi_cmd;      /* heading command [rad], relative to the heading origin */
    float yaw_rate_cmd; /* yaw rate command [rad/s]: turns the heading origin */
    uint8_t arm;        /* 1: run the motors (after the arming sequence); 0: off, clears
                           latched faults */
} balbot_input_t;

/* One sample of controller output. */
typedef struct {
    float u_l;          /* left motor voltage [V] */
    float u_r;          /* right motor voltage [V] */
    int32_t duty_l;     /* signed PWM codes, -BALBOT_PWM_MAX..BALBOT_PWM_MAX */
    int32_t duty_r;
    float e_gamma;      /* gamma - r, position error as a wheel angle [rad] */
    float theta;        /* estimates: tilt [rad], rates [rad/s] */
    float gamma_dot;
    float theta_dot;
    float e_psi;        /* (enc_r - enc_l) - psi_ref in counts (-yaw error / PSI_PER_COUNT) */
    float u_sum;        /* common mode after saturation [V] */
    float u_unsat;      /* common mode before saturation [V] */
    float u_delta;      /* yaw voltage after the headroom clip [V] */
    float x_I;          /* integrator state used in this sample [rad*sample] */
    float x_yaw;        /* yaw integrator used in this sample [count*sample],
                           -x_yaw / (BALBOT_TS BALBOT_PSI_PER_COUNT) in rad*s */
    float v_lim;        /* voltage limit used [V] */
    uint8_t saturated;  /* 1: |u_unsat| > v_lim */
    uint8_t mode;       /* BALBOT_MODE_* */
    uint8_t fault;      /* BALBOT_FAULT_* bits */
} balbot_output_t;

/* Controller state; set it with balbot_init() before the first balbot_step(). */
typedef struct {
#if defined(BALBOT_KALMAN) && BALBOT_KALMAN
    float theta_acc_prev;                  /* this sample's accelerometer tilt [rad] (the
                                              arming restart reads it) */
    float kf_prior[BALBOT_KF_NC];          /* Kalman filter: a priori estimate s[k|k-1] of
                                              the carried states (the plant's, the bias;
                                              the disturbances are 0 there) */
    float kf_post[BALBOT_KF_NC];           /* a posteriori estimate s[k|k] of the same */
    float kf_u[BALBOT_KF_D + 2];           /* common-mode commands sent [V]: u[k-1] ..
                                              u[k-2-d] (0 V while not armed) */
#else
    float theta_acc_prev;                  /* previous accelerometer tilt [rad] */
    float s_tilt[BALBOT_CF_ORDER];         /* states of D(z) (DF2T; BALBOT_CF_BE2: c[k-1..k-2]) */
    float v_prev;                          /* D(z)'s previous input (BALBOT_CF_BE2) */
    int32_t csum_hist[BALBOT_VEL_WINDOW];  /* last N_w (enc_left + enc_right) */
    float theta_hist[BALBOT_VEL_WINDOW];   /* last N_w tilts [rad] */
#endif
    float theta, gamma_dot, theta_dot;     /* last good estimate */
    int32_t csum, cdiff;                   /* its counts: enc_l + enc_r, enc_r - enc_l */
    uint32_t prev_imu[6];                  /* previous raw acc, gyro bits (stuck check) */
    int32_t prev_enc_l, prev_enc_r;
    float x_I;                             /* position integrator [rad*sample] */
    float x_yaw;                           /* yaw integrator [count*sample] */
    float scale;                           /* Newton estimate of 2 PWM_MAX / v_bus [1/V] */
    /* set-points in q = 2^-BALBOT_Q_BITS counts: forward (of enc_l + enc_r) */
    int32_t ref_i;                         /* origin, whole counts */
    int32_t ref_q;                         /* its fraction [q], 0 <= ref_q < 2^Q_BITS */
    int32_t v_q, v_t;                      /* ramped speed, its target [q per sample] */
    int32_t off_q, x_t;                    /* ramped x_cmd offset, its target [q] */
    float v_last, x_last;                  /* last accepted v_cmd, x_cmd */
    /* heading (of enc_r - enc_l), the same */
    int32_t yref_i, yref_q, w_q, w_t, yoff_q, psi_t;
    float w_last, psi_last;
    uint8_t slot;                          /* the command looked at this sample (0..3) */
    uint8_t newton_stage;                  /* the quarter of the Newton step due (0..3) */
    uint8_t newton_wait;                   /* 1: that quarter was postponed by a command
                                              conversion; it runs at the next sample */
    float newton_e;                        /* its partial result: t, e (clamped), 2 - e */
    uint8_t low_fz;                        /* good samples in a row with f_z < FALL_FZ */
    uint16_t settle;                       /* settled samples while arming */
#if defined(BALBOT_KALMAN) && BALBOT_KALMAN
    uint8_t started;                       /* 1 once a good sample set the filter's gamma */
#else
    uint8_t hist_index;                    /* oldest entry of the histories */
    uint8_t started;                       /* 1 once a good sample filled the histories */
#endif
    uint8_t have_prev;
    uint8_t stuck;                         /* identical IMU samples in a row */
    uint8_t bad;                           /* rejected samples in a row */
    uint8_t mode;
    uint8_t latched;                       /* latched fault bits */
} balbot_state_t;

/* Power-on state: DISARMED, filters at rest with tilt theta0 [rad], integrators at 0. */
void balbot_init(balbot_state_t *s, float theta0);

/* Process one sample (call every BALBOT_TS_US microseconds, BALBOT_RATE_HZ times a second). */
void balbot_step(balbot_state_t *s, const balbot_input_t *in, balbot_output_t *out);

#ifdef __cplusplus
}
#endif

#endif /* BALBOT_CONTROLLER_H */
