${banner}
#include "balbot_controller.h"

#include <string.h>

#if !defined(BALBOT_ABI_VERSION) || BALBOT_ABI_VERSION != ${abi}
#error "balbot_gains.h does not fit this controller (ABI version ${abi}): regenerate both"
#endif

/* the sensors the robot has: balbot_gains.h defines BALBOT_NO_ACCEL (a gyro-only robot) or
   BALBOT_NO_GYRO (an accelerometer-only one), neither for a robot with both.  The step never
   reads a missing sensor: the tilt filter runs with that input at zero (no accelerometer:
   theta_acc is the tilt set-point, so theta is the gyro integral high-passed, a leaky
   integration; no gyroscope: the rate input is 0, so theta is the low-passed
   accelerometer tilt), and that sensor's checks are left out */
#if defined(BALBOT_NO_ACCEL) && BALBOT_NO_ACCEL
#define BALBOT_USE_ACCEL 0
#else
#define BALBOT_USE_ACCEL 1
#endif
#if defined(BALBOT_NO_GYRO) && BALBOT_NO_GYRO
#define BALBOT_USE_GYRO 0
#else
#define BALBOT_USE_GYRO 1
#endif
#if !BALBOT_USE_ACCEL && !BALBOT_USE_GYRO
#error "balbot_gains.h: the controller needs an accelerometer, a gyroscope or both"
#endif
/* the estimator: balbot_gains.h defines BALBOT_KALMAN 1 for a robot whose file says
   [estimator] kind = "kalman" (the steady-state Kalman filter, BALBOT_KF_*, replaces the
   complementary tilt filter and the velocity window), nothing for the complementary filter */
#if defined(BALBOT_KALMAN) && BALBOT_KALMAN
#define BALBOT_USE_KALMAN 1
#else
#define BALBOT_USE_KALMAN 0
#endif
#if !BALBOT_USE_ACCEL
/* what stands for the accelerometer tilt: the tilt set-point */
#if defined(BALBOT_HAS_TRIM) && BALBOT_HAS_TRIM
#define BALBOT_TILT_REST BALBOT_THETA_TRIM
#else
#define BALBOT_TILT_REST 0.0f
#endif
#endif

static uint32_t balbot_abs_bits(float x)
{
    /* |x| as its IEEE-754 bit pattern: for x >= 0 the bits order like the values, and a
       NaN or infinity is above every finite limit (cheap compares on an 8-bit MCU) */
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b & 0x7FFFFFFFUL;
}

static uint32_t balbot_bits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

static float balbot_from_bits(uint32_t b)
{
    float x;
    memcpy(&x, &b, sizeof x);
    return x;
}

static float balbot_abs(float x)
{
    return balbot_from_bits(balbot_abs_bits(x));
}

#if BALBOT_USE_ACCEL /* only the accelerometer's readings are compared this way */
static int32_t balbot_key(float x)
{
    /* an int32 that orders like x (non-NaN x): a float compare without a library call */
    const uint32_t b = balbot_bits(x);
    return (b & 0x80000000UL) ? -(int32_t)(b & 0x7FFFFFFFUL) : (int32_t)b;
}
#endif

static float balbot_clip(float u, float limit)
{
    /* min(max(u, -limit), limit), limit >= 0 */
    if (balbot_abs_bits(u) > balbot_bits(limit)) {
        return (balbot_bits(u) & 0x80000000UL) ? -limit : limit;
    }
    return u;
}

static int balbot_same_sign(float a, float b)
{
    /* a b > 0 without the product: both non-zero with equal sign bits */
    return balbot_abs_bits(a) != 0 && balbot_abs_bits(b) != 0
           && ((balbot_bits(a) ^ balbot_bits(b)) & 0x80000000UL) == 0;
}

static int32_t balbot_duty(float u, float scale2)
{
    /* round half away from zero, clipped; a NaN voltage gives duty 0.  scale2 = 2 s:
       floor(|u| s + 0.5) = (floor(2 |u| s) + 1) >> 1 (no addition, the doubling is exact) */
    const uint32_t ab = balbot_abs_bits(u);
    float a2;
    int32_t c;
    if (ab > 0x7F800000UL) {
        return 0;
    }
    a2 = balbot_from_bits(ab) * scale2;
    c = balbot_bits(a2) >= BALBOT_PWM_MAX2_BITS ? (int32_t)BALBOT_PWM_MAX
                                                 : (((int32_t)a2 + 1) >> 1);
    return (balbot_bits(u) & 0x80000000UL) ? -c : c;
}

/* the set-point origin uses an arithmetic right shift (floor) of a negative int32 */
typedef char balbot_asr_check[((-256L >> 8) == -1L) ? 1 : -1];

static int32_t balbot_ramp_q(int32_t y, int32_t target, int32_t step)
{
    /* move y toward target by at most step; land on it exactly (|y|, |target| <= 2^30) */
    const int32_t d = target - y;
    if (d > step) {
        return y + step;
    }
    if (d < -step) {
        return y - step;
    }
    return target;
}

static void balbot_advance(int32_t *whole, int32_t *frac, int32_t rate)
{
    /* origin += rate [q]: whole counts in *whole, 0 <= *frac < 2^Q_BITS */
    *frac += rate;
    *whole += *frac >> BALBOT_Q_BITS;
    *frac &= (int32_t)((1L << BALBOT_Q_BITS) - 1);
}

/* the tilt from the set-point: a robot whose centre of mass is off the body z axis
   balances at BALBOT_THETA_TRIM (balbot_gains.h); s->theta is the body's true tilt */
#if defined(BALBOT_HAS_TRIM) && BALBOT_HAS_TRIM
#define BALBOT_TILT_ERR(theta) ((theta) - BALBOT_THETA_TRIM)
#else
#define BALBOT_TILT_ERR(theta) (theta)
#endif

/* kept out of line: inlined twice, -Os on the AVR spills the step's pointers (+100 cycles) */
#if defined(__GNUC__)
#define BALBOT_NOINLINE __attribute__((noinline))
#else
#define BALBOT_NOINLINE
#endif

static BALBOT_NOINLINE int32_t balbot_error_q(int32_t counts, int32_t whole, int32_t frac_off)
{
    /* counts - (whole + frac_off q) in q, counts - whole clamped to +-(2^(30 - Q_BITS) - 1)
       first: monotonic in counts, within int32 (|frac_off| < 2^30) */
    int32_t d = counts - whole;
    if (d > (1L << (30 - BALBOT_Q_BITS)) - 1) {
        d = (int32_t)((1L << (30 - BALBOT_Q_BITS)) - 1);
    } else if (d < -((1L << (30 - BALBOT_Q_BITS)) - 1)) {
        d = -(int32_t)((1L << (30 - BALBOT_Q_BITS)) - 1);
    }
    return d * (int32_t)(1L << BALBOT_Q_BITS) - frac_off;
}

static void balbot_take(float cmd, float *last, int32_t *target, float k, uint32_t max_bits,
                        uint8_t rate)
{
    /* a changed command (float32 bits): its target in q (float32 product, truncated); beyond
       max_bits clamped to it; non-finite: a rate command means 0 (stop), an offset is
       ignored */
    const uint32_t b = balbot_bits(cmd);
    const uint32_t a = b & 0x7FFFFFFFUL;
    *last = cmd;
    if (a > max_bits) { /* rare: beyond the limit or non-finite */
        if (a >= 0x7F800000UL) {
            if (rate) {
                *target = 0;
            }
            return;
        }
        cmd = balbot_from_bits(max_bits | (b & 0x80000000UL));
    }
    *target = (int32_t)(cmd * k);
}

/* what the look at this sample's set-point command found */
#define BALBOT_LOOK_SAME 0u    /* unchanged (float32 bits) */
#define BALBOT_LOOK_TAKE 1u    /* changed: converted in this sample */
#define BALBOT_LOOK_WAIT 2u    /* changed: waits a sample (a postponed Newton quarter runs) */

static float balbot_q_to_counts(float x)
{
    /* x 2^-Q_BITS exactly (an exponent change; x is integer valued here) */
    uint32_t b = balbot_bits(x);
    if ((b & 0x7F800000UL) > ((uint32_t)BALBOT_Q_BITS << 23)) {
        b -= (uint32_t)BALBOT_Q_BITS << 23;
    } else {
        b &= 0x80000000UL;
    }
    return balbot_from_bits(b);
}

static void balbot_setpoints_at(balbot_state_t *s, int32_t csum, int32_t cdiff)
{
    /* origins at the given counts, every ramp at rest, no command seen */
    s->ref_i = csum;
    s->ref_q = 0;
    s->v_q = 0;
    s->v_t = 0;
    s->off_q = 0;
    s->x_t = 0;
    s->v_last = 0.0f;
    s->x_last = 0.0f;
    s->yref_i = cdiff;
    s->yref_q = 0;
    s->w_q = 0;
    s->w_t = 0;
    s->yoff_q = 0;
    s->psi_t = 0;
    s->w_last = 0.0f;
    s->psi_last = 0.0f;
    s->slot = 0;
}

#if BALBOT_USE_KALMAN
/* the Kalman filter's tilt state is the tilt from the trim; its estimate of the true tilt */
#if defined(BALBOT_HAS_TRIM) && BALBOT_HAS_TRIM
#define BALBOT_KF_TRUE_TILT(x) ((x) + BALBOT_THETA_TRIM)
#else
#define BALBOT_KF_TRUE_TILT(x) (x)
#endif

/* the measurements the correction reads: f_z only when its column of L is not 0 (upright
   without a trim f_z is flat in the tilt: the linearized row and its gain are 0) */
#if BALBOT_USE_ACCEL && !BALBOT_KF_USE_FZ
#define BALBOT_KF_P_USED (BALBOT_KF_P - 1)
#else
#define BALBOT_KF_P_USED BALBOT_KF_P
#endif

static float balbot_kf_dot3(const float *c, const float *x)
{
    /* c[1] x[1] + c[2] x[2] + c[3] x[3]: a row of Phi or of C on theta, gamma_dot,
       theta_dot (gamma enters neither: the robot is translation invariant, the export
       checks it) */
    return c[1] * x[1] + c[2] * x[2] + c[3] * x[3];
}

static void balbot_kf_correct(balbot_state_t *s, const float *y)
{
    /* s[k|k] = s[k|k-1] + L (y - C s[k|k-1] - D u[k-1-d]) on the carried states (the
       plant's and the bias; the disturbances are 0 in s[k|k-1] and their s[k|k] is never
       used: F has zero columns for them); C's structure (the export checks it): enc =
       gamma - theta, gyro = theta_dot + bias, the accelerometer rows on theta, gamma_dot,
       theta_dot and the disturbances.  The first sample after balbot_init puts gamma where
       the encoders say (its encoder innovation is 0) */
    float r[BALBOT_KF_P];
    uint8_t i, j;
    if (!s->started) {
        s->kf_prior[0] = y[0] + s->kf_prior[1];
        s->started = 1;
    }
    r[0] = y[0] - (s->kf_prior[0] - s->kf_prior[1]);
#if BALBOT_USE_GYRO
    r[1] = y[1] - (s->kf_prior[3] + s->kf_prior[BALBOT_KF_BIAS]);
#endif
#if BALBOT_USE_ACCEL
    for (j = BALBOT_KF_P - 2; j < BALBOT_KF_P_USED; ++j) {
        r[j] = y[j] - balbot_kf_dot3(&BALBOT_KF_C[j * BALBOT_KF_N], s->kf_prior)
               - BALBOT_KF_DU[j] * s->kf_u[BALBOT_KF_D];
    }
#endif
    for (i = 0; i < BALBOT_KF_NC; ++i) {
        const float *l = &BALBOT_KF_L[i * BALBOT_KF_P];
        float ls = l[0] * r[0];
        for (j = 1; j < BALBOT_KF_P_USED; ++j) {
            ls += l[j] * r[j];
        }
        s->kf_post[i] = s->kf_prior[i] + ls;
    }
}

/* out of line: called from both ends of the step (armed or not) */
static BALBOT_NOINLINE void balbot_kf_predict(balbot_state_t *s, float u)
{
    /* the common-mode command u sent at this sample [V] (0 while not armed) joins the
       history, then s[k+1|k] = F s[k|k] + G0 u[k-d] + G1 u[k-d-1] with F = diag(Phi, 1, 0,
       0): the plant block (Phi's first column is [1, 0, 0, 0]), the bias carried, the
       disturbances (white) 0 */
    uint8_t i;
    float u0, u1;
    for (i = BALBOT_KF_D + 1; i > 0; --i) {
        s->kf_u[i] = s->kf_u[i - 1];
    }
    s->kf_u[0] = u;
    u0 = s->kf_u[BALBOT_KF_D];
    u1 = s->kf_u[BALBOT_KF_D + 1];
    s->kf_prior[0] = s->kf_post[0] + balbot_kf_dot3(&BALBOT_KF_PHI[0], s->kf_post)
                     + BALBOT_KF_G0[0] * u0 + BALBOT_KF_G1[0] * u1;
    for (i = 1; i < 4; ++i) {
        s->kf_prior[i] = balbot_kf_dot3(&BALBOT_KF_PHI[i * 4], s->kf_post)
                         + BALBOT_KF_G0[i] * u0 + BALBOT_KF_G1[i] * u1;
    }
#if BALBOT_KF_HAS_BIAS
    s->kf_prior[BALBOT_KF_BIAS] = s->kf_post[BALBOT_KF_BIAS];
#endif
}

static void balbot_kf_restart(balbot_state_t *s)
{
    /* the arming restart: at the accelerometer tilt, at rest (gamma at the encoders plus
       the tilt, rates, disturbances and the bias estimate 0: what the filter learned while
       the robot lay or was handled is not trusted, its linear model does not hold there) */
    const float th = s->theta_acc_prev;
    s->kf_post[0] = (float)s->csum * BALBOT_HALF_RAD_PER_COUNT + th;
    s->kf_post[1] = BALBOT_TILT_ERR(th);
    s->kf_post[2] = 0.0f;
    s->kf_post[3] = 0.0f;
#if BALBOT_KF_HAS_BIAS
    s->kf_post[BALBOT_KF_BIAS] = 0.0f;
#endif
    s->theta = th;
    s->gamma_dot = 0.0f;
    s->theta_dot = 0.0f;
}
#endif

/* out of line (it runs only while arming: inlined it costs the armed step cycles): count
   settled samples, arm after BALBOT_ARM_SAMPLES of them.  The first sample of each settle
   run starts the tilt filter at the accelerometer tilt (states at 0), so that a filter
   still converging (order 1 at 0.2 Hz: 0.8 s) cannot arm a tilted robot it reads as upright */
static BALBOT_NOINLINE void balbot_arming(balbot_state_t *s, const balbot_input_t *in, int ok)
{
#if !BALBOT_USE_KALMAN
    uint8_t i;
#endif
#if !BALBOT_USE_ACCEL
    (void)in; /* no accelerometer: no attitude check */
#endif
    if (ok && s->settle == 0u) {
#if BALBOT_USE_KALMAN
        balbot_kf_restart(s);
#else
        s->theta = s->theta_acc_prev;
        s->v_prev = 0.0f;
        s->started = 0; /* and the velocity window (the jump is no motion) */
        for (i = 0; i < BALBOT_CF_ORDER; ++i) {
            s->s_tilt[i] = 0.0f;
        }
#endif
    }
    if (ok && balbot_abs_bits(BALBOT_TILT_ERR(s->theta)) < BALBOT_ARM_TILT_BITS
        && balbot_abs_bits(s->theta_dot) < BALBOT_ARM_RATE_BITS
#if BALBOT_USE_ACCEL
        && balbot_key(BALBOT_IMU_BODY_Z_SIGN * in->acc[BALBOT_IMU_BODY_Z_AXIS])
           >= (int32_t)BALBOT_ARM_FZ_BITS
#endif
        ) {
        if (s->settle < 65535u) {
            s->settle = (uint16_t)(s->settle + 1u);
        }
    } else {
        s->settle = 0;
    }
    if (s->settle >= BALBOT_ARM_SAMPLES) {
        s->mode = BALBOT_MODE_ARMED;
        s->x_I = 0.0f;
        s->x_yaw = 0.0f;
        balbot_setpoints_at(s, s->csum, s->cdiff);
    }
}

void balbot_init(balbot_state_t *s, float theta0)
{
    uint8_t i;
    s->theta_acc_prev = theta0;
#if BALBOT_USE_KALMAN
    /* at rest at the true tilt theta0; bias, disturbances and past commands 0 */
    for (i = 0; i < BALBOT_KF_NC; ++i) {
        s->kf_prior[i] = 0.0f;
    }
    s->kf_prior[1] = BALBOT_TILT_ERR(theta0);
    memcpy(s->kf_post, s->kf_prior, sizeof s->kf_post);
    for (i = 0; i < BALBOT_KF_D + 2; ++i) {
        s->kf_u[i] = 0.0f;
    }
#else
    s->v_prev = 0.0f;
    for (i = 0; i < BALBOT_CF_ORDER; ++i) {
        s->s_tilt[i] = 0.0f;
    }
    for (i = 0; i < BALBOT_VEL_WINDOW; ++i) {
        s->csum_hist[i] = 0;
        s->theta_hist[i] = 0.0f;
    }
#endif
    for (i = 0; i < 6; ++i) {
        s->prev_imu[i] = 0;
    }
    s->theta = theta0; /* theta[k-1] of the order-1 pole form: at rest at theta0 */
    s->gamma_dot = 0.0f;
    s->theta_dot = 0.0f;
    s->csum = 0;
    s->cdiff = 0;
    s->prev_enc_l = 0;
    s->prev_enc_r = 0;
    s->x_I = 0.0f;
    s->x_yaw = 0.0f;
    s->scale = BALBOT_DUTY2_PER_VOLT;
    s->newton_stage = 0;
    s->newton_wait = 0;
    s->newton_e = 0.0f;
    s->low_fz = 0;
    balbot_setpoints_at(s, 0, 0);
    s->settle = 0;
#if !BALBOT_USE_KALMAN
    s->hist_index = 0;
#endif
    s->started = 0;
    s->have_prev = 0;
    s->stuck = 0;
    s->bad = 0;
    s->mode = BALBOT_MODE_DISARMED;
    s->latched = 0;
}

void balbot_step(balbot_state_t *s, const balbot_input_t *in, balbot_output_t *out)
{
    uint8_t fault = 0;
    uint8_t i;
    uint8_t look;
    int ok;
    float v_lim, scale, e_gamma, u, x_i, u_sum, e_y, x_y, u_raw, head, u_delta;
    int saturated, clipped;

    /* 1. sensor checks (a NaN fails every comparison), on the sensors the robot has */
    {
#if BALBOT_USE_ACCEL
        const uint32_t a0 = balbot_abs_bits(in->acc[0]);
        const uint32_t a1 = balbot_abs_bits(in->acc[1]);
        const uint32_t a2 = balbot_abs_bits(in->acc[2]);
#endif
#if BALBOT_USE_ACCEL && BALBOT_USE_GYRO
        ok = a0 <= BALBOT_ACC_MAX_BITS && a1 <= BALBOT_ACC_MAX_BITS && a2 <= BALBOT_ACC_MAX_BITS
             && balbot_abs_bits(in->gyro[0]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[1]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[2]) <= BALBOT_GYRO_MAX_BITS
             && (a0 >= BALBOT_ACC_MIN_BITS || a1 >= BALBOT_ACC_MIN_BITS
                 || a2 >= BALBOT_ACC_MIN_BITS);
#elif BALBOT_USE_ACCEL
        ok = a0 <= BALBOT_ACC_MAX_BITS && a1 <= BALBOT_ACC_MAX_BITS && a2 <= BALBOT_ACC_MAX_BITS
             && (a0 >= BALBOT_ACC_MIN_BITS || a1 >= BALBOT_ACC_MIN_BITS
                 || a2 >= BALBOT_ACC_MIN_BITS);
#else
        ok = balbot_abs_bits(in->gyro[0]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[1]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[2]) <= BALBOT_GYRO_MAX_BITS;
#endif
    }
    if (s->have_prev) {
        const int32_t dl = in->enc_left - s->prev_enc_l;
        const int32_t dr = in->enc_right - s->prev_enc_r;
        if (dl > BALBOT_ENC_STEP_MAX || dl < -BALBOT_ENC_STEP_MAX
            || dr > BALBOT_ENC_STEP_MAX || dr < -BALBOT_ENC_STEP_MAX) {
            ok = 0;
            s->latched |= BALBOT_FAULT_ENCODER; /* the jump would land in the position */
        }
    }
    s->prev_enc_l = in->enc_left;
    s->prev_enc_r = in->enc_right;
    {
        int same = s->have_prev;
        for (i = 0; i < 3; ++i) {
#if BALBOT_USE_ACCEL && BALBOT_USE_GYRO
            const uint32_t a = balbot_bits(in->acc[i]);
            const uint32_t g = balbot_bits(in->gyro[i]);
            same = same && a == s->prev_imu[i] && g == s->prev_imu[3 + i];
            s->prev_imu[i] = a;
            s->prev_imu[3 + i] = g;
#elif BALBOT_USE_ACCEL
            const uint32_t a = balbot_bits(in->acc[i]);
            same = same && a == s->prev_imu[i];
            s->prev_imu[i] = a;
#else
            const uint32_t g = balbot_bits(in->gyro[i]);
            same = same && g == s->prev_imu[3 + i];
            s->prev_imu[3 + i] = g;
#endif
        }
        s->stuck = same ? (uint8_t)(s->stuck < 255u ? s->stuck + 1u : 255u) : (uint8_t)0;
        if (s->stuck >= BALBOT_STUCK_SAMPLES) {
            ok = 0;
        }
    }
    s->have_prev = 1;

    if (ok) {
        /* 2. tilt: theta = theta_acc + D(z) v, D(z) = CF_INCR_NUM / CF_DEN in DF2T */
#if BALBOT_USE_ACCEL
        float f_x = BALBOT_IMU_BODY_X_SIGN * in->acc[BALBOT_IMU_BODY_X_AXIS];
        float f_z = BALBOT_IMU_BODY_Z_SIGN * in->acc[BALBOT_IMU_BODY_Z_AXIS];
        const int32_t kz = balbot_key(f_z);
#endif
#if BALBOT_USE_GYRO
        const float w_y = BALBOT_IMU_BODY_Y_SIGN * in->gyro[BALBOT_IMU_BODY_Y_AXIS];
#endif
        const int32_t csum = in->enc_left + in->enc_right;
#if BALBOT_USE_KALMAN
        /* the Kalman filter's measurements [enc, gyro, f_x, f_z] of the sensors there are:
           the wheel angle relative to the body plus the trim [rad], the body pitch rate
           [rad/s], the raw body specific force (before the tilt's clamp) less its reading at
           rest at the trim [m/s^2] */
        float theta_acc;
        float y[BALBOT_KF_P];
        y[0] = BALBOT_KF_TRUE_TILT((float)csum * BALBOT_HALF_RAD_PER_COUNT);
#if BALBOT_USE_GYRO
        y[1] = w_y;
#endif
#if BALBOT_USE_ACCEL
        y[BALBOT_KF_P - 2] = f_x - BALBOT_KF_F_TRIM_X;
        y[BALBOT_KF_P - 1] = f_z - BALBOT_KF_F_TRIM_Z;
#endif
#else
        float theta_acc, gyro_incr, v, c, theta, theta_dot;
        uint8_t j;
#endif
#if BALBOT_USE_ACCEL
        /* accelerometer tilt, no division: s = -f_x / g, c = f_z / g, theta_acc =
           s (4 - c) / 3 (theta - theta^5 / 30 for |f| = g); beyond 90 deg sign(s) (4 - c) / 3;
           |f_x| clamped to g first, and f_z to >= -g (a shock reads at most 1 rad upright,
           every reading is within 5/3 rad) */
        if (balbot_abs_bits(f_x) > BALBOT_G_BITS) {
            f_x = balbot_from_bits(BALBOT_G_BITS | (balbot_bits(f_x) & 0x80000000UL));
        }
        if (kz >= (int32_t)BALBOT_FALL_FZ_BITS) {
            /* f_z >= FALL_FZ: the usual case, one compare (f_z <= ACC_MAX < 4 g here, so
               4 - c > 0 and |theta_acc| < 4/3) */
            s->low_fz = 0;
            theta_acc = f_x * (f_z * BALBOT_TILT_A + BALBOT_TILT_B);
        } else {
            if (s->low_fz < 255u) {
                s->low_fz = (uint8_t)(s->low_fz + 1u); /* f_z < FALL_FZ: lying on a side? */
            }
            if (kz > 0) {
                theta_acc = f_x * (f_z * BALBOT_TILT_A + BALBOT_TILT_B);
            } else {
                if (kz < -(int32_t)BALBOT_G_BITS) {
                    f_z = -BALBOT_G;
                }
                theta_acc = balbot_from_bits(balbot_bits(f_z * BALBOT_TILT_C + BALBOT_TILT_D)
                                             | (~balbot_bits(f_x) & 0x80000000UL));
            }
        }
#else
        theta_acc = BALBOT_TILT_REST; /* no accelerometer: the input at zero (the set-point) */
#endif
#if BALBOT_USE_KALMAN
        /* 2b. the Kalman filter's correction; the estimate is its a posteriori state (the
           rates straight from it: no velocity window); theta_acc is kept for the arming
           restart */
        s->theta_acc_prev = theta_acc;
        balbot_kf_correct(s, y);
        s->theta = BALBOT_KF_TRUE_TILT(s->kf_post[1]);
        s->gamma_dot = s->kf_post[2];
        s->theta_dot = s->kf_post[3];
#else
#if BALBOT_USE_GYRO
        gyro_incr = BALBOT_TS * w_y;
#else
        gyro_incr = 0.0f; /* no gyroscope: the rate input at zero */
#endif
        v = gyro_incr - (theta_acc - s->theta_acc_prev);
        s->theta_acc_prev = theta_acc;
#if BALBOT_CF_ORDER == 1 && BALBOT_CF_POLE_FORM
        /* order 1 with CF_INCR_NUM[0] = -CF_DEN[1] = p: c[k] = p (v[k] + c[k-1]); with
           theta[k-1] = theta_acc[k-1] + c[k-1] that is the classic
           theta = theta_acc + p (theta[k-1] + Ts w_y - theta_acc) */
        (void)v;
        c = BALBOT_CF_INCR_NUM[0] * (gyro_incr + s->theta - theta_acc);
#elif BALBOT_CF_ORDER == 2 && BALBOT_CF_BE2
        /* CF_INCR_NUM = [b, -b, 0] and CF_DEN[2] = b: D(z) in direct form I,
           c[k] = b (v[k] - v[k-1] - c[k-2]) - CF_DEN[1] c[k-1]; s_tilt = [c[k-1], c[k-2]] */
        c = BALBOT_CF_INCR_NUM[0] * (v - s->v_prev - s->s_tilt[1])
            - BALBOT_CF_DEN[1] * s->s_tilt[0];
        s->v_prev = v;
        s->s_tilt[1] = s->s_tilt[0];
        s->s_tilt[0] = c;
#elif BALBOT_CF_ORDER == 2 && BALBOT_CF_INCR_ANTI
        {
            /* CF_INCR_NUM = [b, -b, 0]: the DF2T with b v formed once */
            const float bv = BALBOT_CF_INCR_NUM[0] * v;
            c = bv + s->s_tilt[0];
            s->s_tilt[0] = s->s_tilt[1] - bv - BALBOT_CF_DEN[1] * c;
            s->s_tilt[1] = -BALBOT_CF_DEN[2] * c;
        }
#else
        c = BALBOT_CF_INCR_NUM[0] * v + s->s_tilt[0];
        for (i = 0; i + 1 < BALBOT_CF_ORDER; ++i) {
            s->s_tilt[i] = BALBOT_CF_INCR_NUM[i + 1] * v - BALBOT_CF_DEN[i + 1] * c
                           + s->s_tilt[i + 1];
        }
        /* CF_INCR_NUM[n] = 0 by construction: the last state has no input term */
        s->s_tilt[BALBOT_CF_ORDER - 1] = -BALBOT_CF_DEN[BALBOT_CF_ORDER] * c;
#endif
        theta = theta_acc + c;

        /* 3. real derivative over N_w samples on integer counts */
        if (!s->started) {
            for (j = 0; j < BALBOT_VEL_WINDOW; ++j) {
                s->csum_hist[j] = csum;
                s->theta_hist[j] = theta;
            }
            s->started = 1;
        }
        j = s->hist_index; /* oldest entry: the value N_w samples ago */
        theta_dot = (theta - s->theta_hist[j]) * BALBOT_VEL_GAIN;
        s->gamma_dot = (float)(csum - s->csum_hist[j]) * BALBOT_GDOT_PER_COUNT + theta_dot;
        s->csum_hist[j] = csum;
        s->theta_hist[j] = theta;
        s->hist_index = (uint8_t)(j + 1u == BALBOT_VEL_WINDOW ? 0u : j + 1u);
        s->theta = theta;
        s->theta_dot = theta_dot;
#endif
        s->csum = csum;
        s->cdiff = in->enc_right - in->enc_left;
        s->bad = 0;
    } else {
        fault |= BALBOT_FAULT_SENSOR;
#if BALBOT_USE_KALMAN
        /* a sample not read: the prediction is the estimate (the held estimate drives the
           law) */
        memcpy(s->kf_post, s->kf_prior, sizeof s->kf_post);
#else
        s->started = 0; /* the velocity window restarts from the next good sample */
#endif
        if (s->bad < 255u) {
            s->bad = (uint8_t)(s->bad + 1u);
        }
        if (s->bad > BALBOT_HOLD_SAMPLES) {
            s->latched |= BALBOT_FAULT_SENSOR_TIMEOUT;
        }
    }

    /* 4. arming and the fall cut-off */
    if (!in->arm) {
        s->latched = 0;
        s->mode = BALBOT_MODE_DISARMED;
    } else if (s->latched) {
        s->mode = BALBOT_MODE_DISARMED;
    } else {
        if (s->mode == BALBOT_MODE_DISARMED) {
            s->mode = BALBOT_MODE_ARMING;
            s->settle = 0;
        }
        if (s->mode == BALBOT_MODE_ARMING) {
            balbot_arming(s, in, ok);
        }
        /* lying on a side reads theta ~ 0: low_fz (good samples in a row with f_z below
           BALBOT_FALL_FZ) tells */
        if (s->mode == BALBOT_MODE_ARMED
            && (balbot_abs_bits(BALBOT_TILT_ERR(s->theta)) > BALBOT_FALL_LIMIT_BITS
#if BALBOT_USE_ACCEL
                || s->low_fz >= BALBOT_FALL_FZ_SAMPLES
#endif
                )) {
            s->latched |= BALBOT_FAULT_FALL;
            s->mode = BALBOT_MODE_DISARMED;
        }
    }
    fault |= s->latched;

    /* 5. bus voltage: a finite positive measurement clamped into [V_BUS_MIN, V_BUS_MAX]
       (outside: FAULT_VBUS; 1/v by Newton, step 7), else (0, negative, NaN, inf) the
       nominal */
    float v_bus = in->v_bus;
    uint8_t measured = 1u;
    {
        const uint32_t vb = balbot_bits(v_bus);
        if (vb - BALBOT_V_BUS_MIN_BITS > BALBOT_V_BUS_MAX_BITS - BALBOT_V_BUS_MIN_BITS) {
            /* outside the window (one unsigned compare when inside) */
            if (vb - 1UL < 0x7F7FFFFFUL) { /* bits 1..0x7F7FFFFF: 0 < v < inf, clamped */
                v_bus = balbot_from_bits(vb < BALBOT_V_BUS_MIN_BITS ? BALBOT_V_BUS_MIN_BITS
                                                                    : BALBOT_V_BUS_MAX_BITS);
                fault |= BALBOT_FAULT_VBUS;
            } else {
                measured = 0u;
                if (vb & 0x7FFFFFFFUL) {
                    fault |= BALBOT_FAULT_VBUS; /* negative, NaN, inf; 0: not measured */
                }
            }
        }
    }
    /* the command limit BALBOT_V_MAX still holds (both positive: compare the bits) */
    v_lim = measured && balbot_bits(v_bus) < balbot_bits(BALBOT_V_MAX) ? v_bus : BALBOT_V_MAX;

    /* 6. the set-point command looked at this sample (armed only: one per sample, in turn
       v_cmd, x_cmd, yaw_rate_cmd, psi_cmd): converted (step 8) when it changed.  Never a
       conversion and a Newton quarter (step 7) in one sample: a conversion postpones the
       quarter due to the next sample (newton_wait), where the quarter has priority and a
       changed command waits (its slot is not advanced; an unchanged one is passed) */
    look = BALBOT_LOOK_SAME;
    if (s->mode == BALBOT_MODE_ARMED) {
        switch (s->slot) {
        case 0u:
            look = balbot_bits(in->v_cmd) != balbot_bits(s->v_last);
            break;
        case 1u:
            look = balbot_bits(in->x_cmd) != balbot_bits(s->x_last);
            break;
        case 2u:
            look = balbot_bits(in->yaw_rate_cmd) != balbot_bits(s->w_last);
            break;
        default:
            look = balbot_bits(in->psi_cmd) != balbot_bits(s->psi_last);
            break;
        }
    }

    /* 7. the bus-voltage scale: with a measurement, scale tracks 2 PWM_MAX / v_bus by a
       Newton step in four quarters, one float operation each (t = v_bus / (2 PWM_MAX);
       e = t scale; f = 2 - e; scale <- scale f), one quarter per sample unless this
       sample converts a command and no quarter is postponed (then the quarter waits a
       sample: its stage does not advance, and it runs the next sample whatever the
       commands do, the changed command looked at waiting instead): a step in 4 samples,
       8 at worst.  e is clamped to [0.5, 1.5] (e (2 - e) alone diverges for e >= 2, a bus
       step of ratio >= 2 inside the window), scale to [SCALE_MIN, SCALE_MAX]: both
       positive, compared as bits; from any e in the window the relative error is below
       1e-3 after 5 steps (20 samples while no command is converted, 40 at worst: every
       command changing at every sample) */
    if (measured) {
        if (look == BALBOT_LOOK_TAKE && !s->newton_wait) {
            s->newton_wait = 1u;
        } else {
            if (look == BALBOT_LOOK_TAKE) {
                look = BALBOT_LOOK_WAIT;
            }
            if (s->newton_stage == 0u) {
                s->newton_e = v_bus * BALBOT_INV_2PWM_MAX;
            } else if (s->newton_stage == 1u) {
                float e = s->newton_e * s->scale;
                if (balbot_bits(e) > 0x3FC00000UL) {
                    e = 1.5f;
                } else if (balbot_bits(e) < 0x3F000000UL) {
                    e = 0.5f;
                }
                s->newton_e = e;
            } else if (s->newton_stage == 2u) {
                s->newton_e = 2.0f - s->newton_e;
            } else {
                float sc = s->scale * s->newton_e;
                if (balbot_bits(sc) > BALBOT_SCALE_MAX_BITS) {
                    sc = BALBOT_SCALE_MAX;
                } else if (balbot_bits(sc) < BALBOT_SCALE_MIN_BITS) {
                    sc = BALBOT_SCALE_MIN;
                }
                s->scale = sc;
            }
            s->newton_stage = (uint8_t)((s->newton_stage + 1u) & 3u);
            s->newton_wait = 0u;
        }
        scale = s->scale;
    } else {
        s->scale = BALBOT_DUTY2_PER_VOLT;
        s->newton_stage = 0;
        s->newton_wait = 0;
        scale = BALBOT_DUTY2_PER_VOLT;
    }

    out->theta = s->theta;
    out->gamma_dot = s->gamma_dot;
    out->theta_dot = s->theta_dot;
    out->v_lim = v_lim;
    out->mode = s->mode;
    out->fault = fault;
    if (s->mode != BALBOT_MODE_ARMED) {
        s->x_I = 0.0f;
        s->x_yaw = 0.0f;
        out->u_l = 0.0f;
        out->u_r = 0.0f;
        out->duty_l = 0;
        out->duty_r = 0;
        out->e_gamma = 0.0f;
        out->u_sum = 0.0f;
        out->u_unsat = 0.0f;
        out->u_delta = 0.0f;
        out->x_I = 0.0f;
        out->x_yaw = 0.0f;
        out->e_psi = 0.0f;
        out->saturated = 0;
#if BALBOT_USE_KALMAN
        balbot_kf_predict(s, 0.0f); /* the motors are off: 0 V sent */
#endif
        return;
    }

    /* 8. set-points in q (int32): the command looked at, converted to q (one float32
       product, truncated) if it changed and does not wait, clamped to BALBOT_*_CMD_MAX (a
       non-finite rate command: 0, a non-finite offset: ignored); the ramps and the origins
       are integer; an idle ramp costs a compare. */
    if (look != BALBOT_LOOK_WAIT) {
        if (look == BALBOT_LOOK_TAKE) {
            switch (s->slot) {
            case 0u:
                balbot_take(in->v_cmd, &s->v_last, &s->v_t, BALBOT_V_CMD_Q,
                            BALBOT_V_CMD_MAX_BITS, 1u);
                break;
            case 1u:
                balbot_take(in->x_cmd, &s->x_last, &s->x_t, BALBOT_X_CMD_Q,
                            BALBOT_X_CMD_MAX_BITS, 0u);
                break;
            case 2u:
                balbot_take(in->yaw_rate_cmd, &s->w_last, &s->w_t, BALBOT_W_CMD_Q,
                            BALBOT_W_CMD_MAX_BITS, 1u);
                break;
            default:
                balbot_take(in->psi_cmd, &s->psi_last, &s->psi_t, BALBOT_PSI_CMD_Q,
                            BALBOT_PSI_CMD_MAX_BITS, 0u);
                break;
            }
        }
        s->slot = (uint8_t)((s->slot + 1u) & 3u);
    }
    if (s->v_q != s->v_t) {
        s->v_q = balbot_ramp_q(s->v_q, s->v_t, BALBOT_RAMP_ACCEL_Q);
    }
    if (s->v_q != 0) {
        balbot_advance(&s->ref_i, &s->ref_q, s->v_q);
    }
    if (s->off_q != s->x_t) {
        s->off_q = balbot_ramp_q(s->off_q, s->x_t, BALBOT_RAMP_SPEED_Q);
    }
    if (s->w_q != s->w_t) {
        s->w_q = balbot_ramp_q(s->w_q, s->w_t, BALBOT_YAW_RAMP_ACCEL_Q);
    }
    if (s->w_q != 0) {
        balbot_advance(&s->yref_i, &s->yref_q, s->w_q);
    }
    if (s->yoff_q != s->psi_t) {
        s->yoff_q = balbot_ramp_q(s->yoff_q, s->psi_t, BALBOT_YAW_RAMP_RATE_Q);
    }

    /* 9. u = -K (x_hat - Nx r) - Ki x_I (Nx = [1, 0, 0, 0], Nu = 0), saturated */
    e_gamma = (float)balbot_error_q(s->csum, s->ref_i, s->ref_q + s->off_q)
              * BALBOT_HALF_RAD_PER_Q + s->theta;
    u = -BALBOT_K[0] * e_gamma - BALBOT_K[1] * BALBOT_TILT_ERR(s->theta)
        - BALBOT_K[2] * s->gamma_dot - BALBOT_K[3] * s->theta_dot;
    x_i = s->x_I;
#if BALBOT_HAS_INTEGRAL
    u -= BALBOT_KI * x_i;
#endif
    saturated = balbot_abs_bits(u) > balbot_bits(v_lim);
    u_sum = balbot_clip(u, v_lim);

    /* 10. x_I[k+1] = x_I[k] + (y - r), skipped when saturated and pushing further */
#if BALBOT_HAS_INTEGRAL
#if BALBOT_KI_NEGATIVE
    if (!(BALBOT_ANTI_WINDUP && saturated && balbot_same_sign(e_gamma, u))) {
#else
    if (!(BALBOT_ANTI_WINDUP && saturated && balbot_same_sign(-e_gamma, u))) {
#endif
        s->x_I = x_i + e_gamma;
    }
#endif

    /* 11. yaw PI, clipped to the headroom the common mode leaves, with anti-windup */
    /* in count units: e_c = (enc_r - enc_l) - psi_ref counts = -e / BALBOT_PSI_PER_COUNT,
       x_c = -x_yaw / (BALBOT_TS BALBOT_PSI_PER_COUNT) */
    e_y = balbot_q_to_counts((float)balbot_error_q(s->cdiff, s->yref_i, s->yref_q + s->yoff_q));
    x_y = s->x_yaw;
    u_raw = BALBOT_YAW_KP_C * e_y + BALBOT_YAW_KI_C * x_y;
    head = v_lim - balbot_abs(u_sum);
    clipped = balbot_abs_bits(u_raw) > balbot_bits(head); /* head >= 0 */
    u_delta = clipped ? ((balbot_bits(u_raw) & 0x80000000UL) ? -head : head) : u_raw;
    if (!(clipped && balbot_same_sign(-e_y, u_raw))) {
        s->x_yaw = balbot_clip(x_y + e_y, BALBOT_X_YAW_MAX_C);
    }

    /* 12. wheel voltages (within +-v_lim by construction) and PWM duty codes */
    out->u_l = u_sum - u_delta;
    out->u_r = u_sum + u_delta;
    out->duty_l = balbot_duty(out->u_l, scale);
    out->duty_r = balbot_duty(out->u_r, scale);
    out->e_gamma = e_gamma;
    out->u_sum = u_sum;
    out->u_unsat = u;
    out->u_delta = u_delta;
    out->x_I = x_i;
    out->x_yaw = x_y;
    out->e_psi = e_y;
    out->saturated = (uint8_t)saturated;
#if BALBOT_USE_KALMAN
    balbot_kf_predict(s, u_sum); /* 13. the filter's prediction with the command sent */
#endif
}
