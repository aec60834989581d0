/*
 * A stand-in for OpenHaptics' libHD.so, for tests of the `openhaptics` backend.
 *
 * It exports the HD functions the backend uses, with the constant values of OpenHaptics 3.x
 * hdDefines.h, runs its own scheduler thread at the requested rate (1 kHz) calling the
 * registered callbacks, and plays a scripted device: joint and gimbal angles (keyframes,
 * linear in between), buttons, calibration states, the nominal force limits, a failing
 * hdInitDevice, and a communication error from a given time on. It records every
 * non-frame call in order and every frame's committed force, and writes them to a file when
 * the device is disabled (or when the library is unloaded, if it never was).
 *
 * Environment:
 *   STUB_HD_SCRIPT  path of the script (optional: without it, a still, calibrated device)
 *   STUB_HD_RECORD  path of the record to write (optional)
 *
 * Script lines (times in seconds of scheduler time: frame index / rate, 0 at the first
 * frame), '#' starts a comment:
 *   max_force N                  HD_NOMINAL_MAX_FORCE (default 3.3)
 *   max_continuous_force N       HD_NOMINAL_MAX_CONTINUOUS_FORCE (default 0.88)
 *   init_error CODE              hdInitDevice fails with CODE (e.g. 0x0302)
 *   calibration T STATE          from T on: ok | needs_update | needs_manual | 0xNNNN
 *   calibration_style MASK       HD_CALIBRATION_STYLE (default 4, HD_CALIBRATION_INKWELL)
 *   buttons T MASK               from T on: bit 0 button 1, bit 1 button 2
 *   pose T J1 J2 J3 G1 G2 G3     keyframe of joint and gimbal angles, rad
 *   comm_error T                 from T on every frame ends with HD_COMM_ERROR
 *
 * Record lines:
 *   call NAME [ARG]              non-frame calls, in order
 *   frame K T_S CAL ENABLED FX FY FZ ERROR   one per frame ended, force committed in it, N
 *   violation TEXT               a use of the API the real library would refuse
 *   end FRAMES
 *
 * The stylus transform is a pure translation: the wrist centre of the Omni's geometry
 * (L1 = L2 = 133.35 mm) for the scripted joint angles, in mm, device axes.
 *
 * hdUpdateCalibration(style) with a supported style turns a needs_update state into ok for the
 * rest of the run (a needs_manual state stays: only the operator can change it).
 *
 * The one device is "stub": hdInitDevice accepts HD_DEFAULT_DEVICE (null), "Default Device"
 * or "stub" and fails on any other name.
 *
 * Built with -DSTUB_HD_OMIT_CHECK_CALIBRATION it lacks hdCheckCalibration (for the test of
 * a library with a missing symbol).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDerror;
typedef unsigned int HDCallbackCode;
typedef unsigned long HDSchedulerHandle;
typedef unsigned short HDushort;
typedef HDCallbackCode (*HDSchedulerCallback)(void *);

typedef struct {
    HDerror errorCode;
    int internalErrorCode;
    HHD hHD;
} HDErrorInfo;

#define HD_INVALID_HANDLE 0xFFFFFFFFu
#define HD_SUCCESS 0x0000
#define HD_COMM_ERROR 0x0302
#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_POSITION 0x2050
#define HD_CURRENT_TRANSFORM 0x2052
#define HD_CURRENT_JOINT_ANGLES 0x2100
#define HD_CURRENT_GIMBAL_ANGLES 0x2150
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_NOMINAL_MAX_CONTINUOUS_FORCE 0x2604
#define HD_NOMINAL_MAX_DAMPING 0x2609
#define HD_CURRENT_FORCE 0x2700
#define HD_FORCE_OUTPUT 0x4000
#define HD_MAX_FORCE_CLAMPING 0x4001
#define HD_CALIBRATION_OK 0x5000
#define HD_CALIBRATION_NEEDS_UPDATE 0x5001
#define HD_CALIBRATION_NEEDS_MANUAL_INPUT 0x5002
#define HD_CALIBRATION_STYLE 0x2555
#define HD_CALIBRATION_INKWELL (1 << 2)
#define HD_CALLBACK_DONE 0
#define HD_CALLBACK_CONTINUE 1

#define STUB_HANDLE 1u
#define LINK_MM 133.35
#define MAX_KEYS 256
#define MAX_CALLBACKS 8
#define MAX_ERRORS 64

/* ---------------------------------------------------------------- script */

typedef struct { double t; double v[6]; } PoseKey;
typedef struct { double t; unsigned v; } StepKey;

static PoseKey poses[MAX_KEYS];
static int n_poses;
static StepKey cals[MAX_KEYS];
static int n_cals;
static StepKey buttons[MAX_KEYS];
static int n_buttons;
static double max_force_n = 3.3;
static double max_continuous_force_n = 0.88;
/* N s/mm, as OpenHaptics reports it; 0 or less: the parameter is unsupported. */
static double max_damping_n_s_per_mm = 0.002;
static unsigned init_error;
static double comm_error_t = -1.0;
static unsigned calibration_style = HD_CALIBRATION_INKWELL;
static int calibration_updated;

/* ---------------------------------------------------------------- state */

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;     /* callbacks run under it */
static pthread_mutex_t err_lock = PTHREAD_MUTEX_INITIALIZER; /* the error queue */
static pthread_mutex_t log_lock = PTHREAD_MUTEX_INITIALIZER; /* the call log */
static pthread_t sched_thread;
static int sched_running; /* __atomic */
static int sched_started;
static unsigned long rate_hz = 1000;
static unsigned long long frame_index; /* frames begun so far */
static int device_open, device_disabled, force_output, clamping;

static struct {
    HDSchedulerCallback cb;
    void *user;
    HDushort priority;
    unsigned long handle;
} callbacks[MAX_CALLBACKS];
static int n_callbacks;
static unsigned long next_handle = 1;

static HDerror errors[MAX_ERRORS];
static int n_errors;

/* the open frame */
static int in_frame;
static pthread_t frame_thread;
static double frame_t;
static double frame_pose[6];
static unsigned frame_cal, frame_buttons;
static double frame_force[3];

/* record */
typedef struct {
    unsigned long long k;
    double t, f[3];
    unsigned cal;
    int enabled, error;
} FrameRec;
static FrameRec *frames;
static size_t n_frames, cap_frames;
static char *calls;
static size_t calls_len, calls_cap;
static int record_written;

static void append_text(const char *s) {
    pthread_mutex_lock(&log_lock);
    size_t n = strlen(s);
    if (calls_len + n + 1 > calls_cap) {
        size_t cap = calls_cap ? calls_cap * 2 : 4096;
        while (cap < calls_len + n + 1) cap *= 2;
        char *p = realloc(calls, cap);
        if (!p) {
            pthread_mutex_unlock(&log_lock);
            return;
        }
        calls = p;
        calls_cap = cap;
    }
    memcpy(calls + calls_len, s, n + 1);
    calls_len += n;
    pthread_mutex_unlock(&log_lock);
}

static void note_call(const char *name, long long arg, int has_arg) {
    char line[128];
    if (has_arg)
        snprintf(line, sizeof line, "call %s 0x%llx\n", name, arg);
    else
        snprintf(line, sizeof line, "call %s\n", name);
    append_text(line);
}

static void violation(const char *what) {
    char line[256];
    snprintf(line, sizeof line, "violation %s\n", what);
    append_text(line);
}

static void push_error(HDerror e) {
    pthread_mutex_lock(&err_lock);
    if (n_errors < MAX_ERRORS) errors[n_errors++] = e;
    pthread_mutex_unlock(&err_lock);
}

static int running(void) { return __atomic_load_n(&sched_running, __ATOMIC_ACQUIRE); }

static void write_record(void) {
    const char *path = getenv("STUB_HD_RECORD");
    if (record_written || !path) return;
    record_written = 1;
    FILE *f = fopen(path, "w");
    if (!f) return;
    if (calls) fputs(calls, f);
    for (size_t i = 0; i < n_frames; i++) {
        FrameRec *r = &frames[i];
        fprintf(f, "frame %llu %.6f 0x%x %d %.17g %.17g %.17g %d\n", r->k, r->t, r->cal,
                r->enabled, r->f[0], r->f[1], r->f[2], r->error);
    }
    fprintf(f, "end %zu\n", n_frames);
    fclose(f);
}

/* ---------------------------------------------------------------- script loading */

static int parse_uint(const char *s, unsigned *out) {
    char *end;
    errno = 0;
    unsigned long v = strtoul(s, &end, 0);
    if (errno || end == s) return 0;
    *out = (unsigned)v;
    return 1;
}

static void load_script(void) {
    const char *path = getenv("STUB_HD_SCRIPT");
    if (!path) return;
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "stub libHD: cannot open STUB_HD_SCRIPT %s\n", path);
        abort();
    }
    char line[512];
    int lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *hash = strchr(line, '#');
        if (hash) *hash = 0;
        char key[64], a[64];
        double t, v[6];
        if (sscanf(line, "%63s", key) != 1) continue;
        int ok = 0;
        if (!strcmp(key, "max_force")) {
            ok = sscanf(line, "%*s %lf", &max_force_n) == 1;
        } else if (!strcmp(key, "max_continuous_force")) {
            ok = sscanf(line, "%*s %lf", &max_continuous_force_n) == 1;
        } else if (!strcmp(key, "max_damping")) {
            ok = sscanf(line, "%*s %lf", &max_damping_n_s_per_mm) == 1;
        } else if (!strcmp(key, "init_error")) {
            ok = sscanf(line, "%*s %63s", a) == 1 && parse_uint(a, &init_error);
        } else if (!strcmp(key, "calibration_style")) {
            ok = sscanf(line, "%*s %63s", a) == 1 && parse_uint(a, &calibration_style);
        } else if (!strcmp(key, "comm_error")) {
            ok = sscanf(line, "%*s %lf", &comm_error_t) == 1;
        } else if (!strcmp(key, "calibration") && n_cals < MAX_KEYS) {
            if (sscanf(line, "%*s %lf %63s", &t, a) == 2) {
                unsigned s = 0;
                if (!strcmp(a, "ok")) s = HD_CALIBRATION_OK, ok = 1;
                else if (!strcmp(a, "needs_update")) s = HD_CALIBRATION_NEEDS_UPDATE, ok = 1;
                else if (!strcmp(a, "needs_manual")) s = HD_CALIBRATION_NEEDS_MANUAL_INPUT, ok = 1;
                else ok = parse_uint(a, &s);
                cals[n_cals].t = t;
                cals[n_cals].v = s;
                n_cals += ok;
            }
        } else if (!strcmp(key, "buttons") && n_buttons < MAX_KEYS) {
            unsigned m;
            if (sscanf(line, "%*s %lf %63s", &t, a) == 2 && parse_uint(a, &m)) {
                buttons[n_buttons].t = t;
                buttons[n_buttons].v = m;
                n_buttons++;
                ok = 1;
            }
        } else if (!strcmp(key, "pose") && n_poses < MAX_KEYS) {
            if (sscanf(line, "%*s %lf %lf %lf %lf %lf %lf %lf", &t, &v[0], &v[1], &v[2], &v[3],
                       &v[4], &v[5]) == 7) {
                poses[n_poses].t = t;
                memcpy(poses[n_poses].v, v, sizeof v);
                n_poses++;
                ok = 1;
            }
        }
        if (!ok) {
            fprintf(stderr, "stub libHD: %s:%d: cannot read `%s`\n", path, lineno, line);
            abort();
        }
    }
    fclose(f);
}

__attribute__((constructor)) static void stub_init(void) { load_script(); }

__attribute__((destructor)) static void stub_fini(void) {
    if (running()) {
        violation("library unloaded with the scheduler running");
    }
    write_record();
}

static unsigned step_at(const StepKey *keys, int n, double t, unsigned dflt) {
    unsigned v = dflt;
    for (int i = 0; i < n; i++)
        if (t >= keys[i].t) v = keys[i].v;
    return v;
}

static void pose_at(double t, double out[6]) {
    if (n_poses == 0) {
        static const double rest[6] = {0.0, 0.5, 0.2, 0.0, 0.0, 0.0};
        memcpy(out, rest, sizeof rest);
        return;
    }
    if (t <= poses[0].t) {
        memcpy(out, poses[0].v, sizeof poses[0].v);
        return;
    }
    for (int i = 1; i < n_poses; i++) {
        if (t <= poses[i].t) {
            double s = (t - poses[i - 1].t) / (poses[i].t - poses[i - 1].t);
            for (int j = 0; j < 6; j++)
                out[j] = poses[i - 1].v[j] + s * (poses[i].v[j] - poses[i - 1].v[j]);
            return;
        }
    }
    memcpy(out, poses[n_poses - 1].v, sizeof poses[0].v);
}

static double now_t(void) { return (double)frame_index / (double)rate_hz; }

static unsigned calibration_at(double t) {
    unsigned c = step_at(cals, n_cals, t, HD_CALIBRATION_OK);
    if (c == HD_CALIBRATION_NEEDS_UPDATE && __atomic_load_n(&calibration_updated, __ATOMIC_ACQUIRE))
        c = HD_CALIBRATION_OK;
    return c;
}

/* ---------------------------------------------------------------- device */

HHD hdInitDevice(const char *name) {
    note_call("hdInitDevice", 0, 0);
    if (name && strcmp(name, "Default Device") && strcmp(name, "stub")) {
        push_error(0x0300); /* no such device: the stub has one called "stub" */
        return HD_INVALID_HANDLE;
    }
    if (init_error) {
        push_error(init_error);
        return HD_INVALID_HANDLE;
    }
    device_open = 1;
    return STUB_HANDLE;
}

void hdDisableDevice(HHD h) {
    note_call("hdDisableDevice", h, 1);
    if (h != STUB_HANDLE || !device_open) violation("hdDisableDevice of a device not open");
    if (running()) violation("hdDisableDevice with the scheduler running");
    device_open = 0;
    device_disabled = 1;
    write_record();
}

HHD hdGetCurrentDevice(void) { return device_open ? STUB_HANDLE : HD_INVALID_HANDLE; }

HDErrorInfo hdGetError(void) {
    HDErrorInfo e = {HD_SUCCESS, 0, STUB_HANDLE};
    pthread_mutex_lock(&err_lock);
    if (n_errors > 0) {
        e.errorCode = errors[0];
        e.internalErrorCode = 42;
        memmove(errors, errors + 1, (size_t)(n_errors - 1) * sizeof errors[0]);
        n_errors--;
    }
    pthread_mutex_unlock(&err_lock);
    return e;
}

void hdEnable(HDenum cap) {
    note_call("hdEnable", cap, 1);
    if (!device_open) violation("hdEnable without a device");
    if (cap == HD_FORCE_OUTPUT) force_output = 1;
    else if (cap == HD_MAX_FORCE_CLAMPING) clamping = 1;
    else violation("hdEnable of an unknown capability");
}

void hdDisable(HDenum cap) {
    note_call("hdDisable", cap, 1);
    if (cap == HD_FORCE_OUTPUT) force_output = 0;
    else if (cap == HD_MAX_FORCE_CLAMPING) clamping = 0;
    else violation("hdDisable of an unknown capability");
}

#ifndef STUB_HD_OMIT_CHECK_CALIBRATION
HDenum hdCheckCalibration(void) {
    if (in_frame) return frame_cal;
    return calibration_at(now_t());
}
#endif

void hdUpdateCalibration(HDenum style) {
    note_call("hdUpdateCalibration", style, 1);
    if (in_frame && pthread_equal(pthread_self(), frame_thread))
        violation("hdUpdateCalibration inside a frame");
    if (!(style & calibration_style)) {
        violation("hdUpdateCalibration with a style the device does not support");
        push_error(0x0101);
        return;
    }
    if (calibration_at(now_t()) == HD_CALIBRATION_NEEDS_UPDATE)
        __atomic_store_n(&calibration_updated, 1, __ATOMIC_RELEASE);
}

/* ---------------------------------------------------------------- frames */

void hdBeginFrame(HHD h) {
    if (h != STUB_HANDLE || !device_open) violation("hdBeginFrame without a device");
    if (!running() || !pthread_equal(pthread_self(), sched_thread))
        violation("hdBeginFrame outside the scheduler thread");
    if (in_frame) violation("hdBeginFrame inside a frame");
    in_frame = 1;
    frame_thread = pthread_self();
    frame_t = now_t();
    frame_cal = calibration_at(frame_t);
    frame_buttons = step_at(buttons, n_buttons, frame_t, 0);
    pose_at(frame_t, frame_pose);
    if (frame_cal != HD_CALIBRATION_OK) {
        /* Encoders not referenced yet: the device reads zeros. */
        memset(frame_pose, 0, sizeof frame_pose);
    }
    frame_force[0] = frame_force[1] = frame_force[2] = 0.0;
}

void hdEndFrame(HHD h) {
    if (h != STUB_HANDLE) violation("hdEndFrame of another device");
    if (!in_frame) {
        violation("hdEndFrame without hdBeginFrame");
        return;
    }
    in_frame = 0;
    int err = comm_error_t >= 0.0 && frame_t >= comm_error_t;
    if (err) push_error(HD_COMM_ERROR);
    for (int j = 0; j < 3; j++)
        if (!isfinite(frame_force[j])) violation("non-finite force");
    if (n_frames == cap_frames) {
        size_t cap = cap_frames ? cap_frames * 2 : 16384;
        FrameRec *p = realloc(frames, cap * sizeof *p);
        if (!p) return;
        frames = p;
        cap_frames = cap;
    }
    FrameRec *r = &frames[n_frames++];
    r->k = frame_index;
    r->t = frame_t;
    r->cal = frame_cal;
    r->enabled = force_output;
    r->error = err;
    memcpy(r->f, frame_force, sizeof r->f);
}

static void require_frame(const char *what) {
    if (!in_frame || !pthread_equal(pthread_self(), frame_thread)) {
        char m[128];
        snprintf(m, sizeof m, "%s outside a frame", what);
        violation(m);
    }
}

void hdGetDoublev(HDenum p, double *v) {
    switch (p) {
    case HD_NOMINAL_MAX_FORCE:
        v[0] = max_force_n;
        return;
    case HD_NOMINAL_MAX_CONTINUOUS_FORCE:
        v[0] = max_continuous_force_n;
        return;
    case HD_NOMINAL_MAX_DAMPING:
        if (max_damping_n_s_per_mm > 0) {
            v[0] = max_damping_n_s_per_mm;
        } else {
            push_error(0x0100); /* HD_INVALID_ENUM: an older device without it */
        }
        return;
    case HD_CURRENT_JOINT_ANGLES:
        require_frame("HD_CURRENT_JOINT_ANGLES");
        memcpy(v, frame_pose, 3 * sizeof(double));
        return;
    case HD_CURRENT_GIMBAL_ANGLES:
        require_frame("HD_CURRENT_GIMBAL_ANGLES");
        memcpy(v, frame_pose + 3, 3 * sizeof(double));
        return;
    case HD_CURRENT_POSITION:
    case HD_CURRENT_TRANSFORM: {
        require_frame("HD_CURRENT_TRANSFORM");
        /* Wrist centre: waist sign flipped, the elbow measured against ground. */
        double q1 = -frame_pose[0], j2 = frame_pose[1], j3 = frame_pose[2];
        double r = LINK_MM * cos(j2) + LINK_MM * sin(j3);
        double hgt = LINK_MM * sin(j2) - LINK_MM * cos(j3);
        double pos[3] = {r * sin(q1), hgt, r * cos(q1)};
        if (p == HD_CURRENT_POSITION) {
            memcpy(v, pos, sizeof pos);
        } else {
            memset(v, 0, 16 * sizeof(double));
            v[0] = v[5] = v[10] = v[15] = 1.0;
            v[12] = pos[0];
            v[13] = pos[1];
            v[14] = pos[2];
        }
        return;
    }
    case HD_CURRENT_FORCE:
        require_frame("HD_CURRENT_FORCE");
        memcpy(v, frame_force, sizeof frame_force);
        return;
    default:
        violation("hdGetDoublev of an unknown parameter");
        push_error(0x0100);
    }
}

void hdGetIntegerv(HDenum p, int *v) {
    if (p == HD_CALIBRATION_STYLE) {
        v[0] = (int)calibration_style;
        return;
    }
    if (p == HD_CURRENT_BUTTONS) {
        require_frame("HD_CURRENT_BUTTONS");
        v[0] = (int)frame_buttons;
        return;
    }
    violation("hdGetIntegerv of an unknown parameter");
    push_error(0x0100);
}

void hdSetDoublev(HDenum p, const double *v) {
    if (p != HD_CURRENT_FORCE) {
        violation("hdSetDoublev of an unknown parameter");
        push_error(0x0100);
        return;
    }
    require_frame("hdSetDoublev(HD_CURRENT_FORCE)");
    memcpy(frame_force, v, sizeof frame_force);
    double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (clamping && n > max_force_n) {
        for (int j = 0; j < 3; j++) frame_force[j] *= max_force_n / n;
    }
}

/* ---------------------------------------------------------------- scheduler */

HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *user, HDushort prio) {
    note_call("hdScheduleAsynchronous", prio, 1);
    pthread_mutex_lock(&lock);
    HDSchedulerHandle h = 0;
    if (n_callbacks < MAX_CALLBACKS) {
        int i = n_callbacks++;
        /* Highest priority first. */
        while (i > 0 && callbacks[i - 1].priority < prio) {
            callbacks[i] = callbacks[i - 1];
            i--;
        }
        callbacks[i].cb = cb;
        callbacks[i].user = user;
        callbacks[i].priority = prio;
        callbacks[i].handle = h = next_handle++;
    } else {
        push_error(0x0501);
    }
    pthread_mutex_unlock(&lock);
    return h;
}

void hdUnschedule(HDSchedulerHandle h) {
    note_call("hdUnschedule", (long long)h, 1);
    pthread_mutex_lock(&lock);
    int found = 0;
    for (int i = 0; i < n_callbacks; i++) {
        if (callbacks[i].handle == h) {
            memmove(&callbacks[i], &callbacks[i + 1], (size_t)(n_callbacks - i - 1) * sizeof callbacks[0]);
            n_callbacks--;
            found = 1;
            break;
        }
    }
    pthread_mutex_unlock(&lock);
    if (!found) violation("hdUnschedule of a callback not scheduled");
}

void hdSetSchedulerRate(unsigned long r) {
    note_call("hdSetSchedulerRate", (long long)r, 1);
    if (running()) violation("hdSetSchedulerRate with the scheduler running");
    if (r < 100 || r > 10000) {
        push_error(0x0101);
        return;
    }
    rate_hz = r;
}

static void *scheduler_main(void *arg) {
    (void)arg;
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    long period_ns = 1000000000L / (long)rate_hz;
    while (running()) {
        pthread_mutex_lock(&lock);
        for (int i = 0; i < n_callbacks;) {
            HDCallbackCode c = callbacks[i].cb(callbacks[i].user);
            if (in_frame) {
                violation("callback returned inside a frame");
                in_frame = 0;
            }
            if (c == HD_CALLBACK_DONE) {
                memmove(&callbacks[i], &callbacks[i + 1], (size_t)(n_callbacks - i - 1) * sizeof callbacks[0]);
                n_callbacks--;
            } else {
                i++;
            }
        }
        frame_index++;
        pthread_mutex_unlock(&lock);
        next.tv_nsec += period_ns;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec++;
        }
        struct timespec now;
        clock_gettime(CLOCK_MONOTONIC, &now);
        /* Far behind (a stalled machine): do not burst to catch up. */
        if ((now.tv_sec - next.tv_sec) * 1000000000L + (now.tv_nsec - next.tv_nsec) > 20 * period_ns)
            next = now;
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
    }
    return NULL;
}

void hdStartScheduler(void) {
    note_call("hdStartScheduler", 0, 0);
    if (!device_open) violation("hdStartScheduler without a device");
    if (sched_started) {
        violation("hdStartScheduler twice");
        return;
    }
    sched_started = 1;
    __atomic_store_n(&sched_running, 1, __ATOMIC_RELEASE);
    if (pthread_create(&sched_thread, NULL, scheduler_main, NULL) != 0) {
        __atomic_store_n(&sched_running, 0, __ATOMIC_RELEASE);
        push_error(0x0304);
    }
}

void hdStopScheduler(void) {
    note_call("hdStopScheduler", 0, 0);
    if (!running()) return;
    __atomic_store_n(&sched_running, 0, __ATOMIC_RELEASE);
    pthread_join(sched_thread, NULL);
}
