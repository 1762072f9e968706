#include "pcnmpc/helper_thread.hpp"

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <thread>

#if defined(__unix__) || defined(__APPLE__)
#include <unistd.h>
#define PCNMPC_HAVE_GETPID 1
#endif

namespace pcnmpc {

namespace {
constexpr int kSpins = 1000;  // a few microseconds of waiting awake
inline void pause() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#else
  std::this_thread::yield();
#endif
}
}  // namespace

struct HelperThread::State {
  std::mutex m;
  std::condition_variable cv;
  std::atomic<std::uint64_t> generation{0};  // a new loop was posted (written under m)
  bool stop = false;                          // guarded by m
  // The loop in progress. fn, ctx and n are written before `open` is set and read after it is
  // seen set (sequentially consistent atomics order them).
  void (*fn)(void*, int, int) = nullptr;
  void* ctx = nullptr;
  int n = 0;
  std::atomic<int> next{0};        // next item to take
  std::atomic<bool> open{false};   // the helper may take items
  std::atomic<int> active{0};      // the helper is inside a loop
  std::thread thread;
  long pid = 0;  // the process that started the thread (a forked child has no helper)

  void work() {
    std::uint64_t seen = 0;
    for (;;) {
      // The loops of one prepare() come a few microseconds apart: wait for the next one awake
      // that long (a wake-up from the condition variable takes longer), then sleep.
      for (int spin = 0; spin < kSpins && generation.load() == seen; ++spin) pause();
      if (generation.load() == seen) {
        std::unique_lock<std::mutex> lk(m);
        cv.wait(lk, [&] { return stop || generation.load() != seen; });
        if (stop) return;
      }
      seen = generation.load();
      // Dekker with the caller's `open = false; wait for active == 0`: either the caller sees
      // this increment and waits, or this thread sees the loop closed and takes nothing.
      active.fetch_add(1);
      if (open.load()) {
        for (int i = next.fetch_add(1); i < n; i = next.fetch_add(1)) fn(ctx, 1, i);
      }
      active.fetch_sub(1);
    }
  }
};

namespace {
long process_id() {
#ifdef PCNMPC_HAVE_GETPID
  return static_cast<long>(::getpid());
#else
  return 0;
#endif
}
}  // namespace

HelperThread::HelperThread() : s_(std::make_unique<State>()) {
  s_->pid = process_id();
  s_->thread = std::thread([st = s_.get()] { st->work(); });
}

HelperThread::~HelperThread() {
  if (process_id() != s_->pid) {
    // A forked child: the thread stayed in the parent, there is nothing to join. run() worked
    // without it (the caller takes every item); the state is left as it is.
    (void)s_.release();
    return;
  }
  {
    std::lock_guard<std::mutex> lk(s_->m);
    s_->stop = true;
  }
  s_->cv.notify_one();
  s_->thread.join();
}

int HelperThread::run(int n, void (*fn)(void*, int, int), void* ctx) {
  State& s = *s_;
  {
    std::lock_guard<std::mutex> lk(s.m);
    s.fn = fn;
    s.ctx = ctx;
    s.n = n;
    s.next.store(0);
    s.open.store(true);
    s.generation.fetch_add(1);
  }
  s.cv.notify_one();
  int mine = 0;
  for (int i = s.next.fetch_add(1); i < n; i = s.next.fetch_add(1), ++mine) fn(ctx, 0, i);
  s.open.store(false);
  while (s.active.load() > 0) std::this_thread::yield();  // the helper finishes its last item
  return n - mine;
}

}  // namespace pcnmpc
