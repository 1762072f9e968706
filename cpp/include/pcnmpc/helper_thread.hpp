// One persistent helper thread that shares loops of independent items with the calling thread
// (RtiController::prepare's nodes). Items are taken dynamically, whichever thread is free takes the
// next, so a helper that wakes late costs the caller nothing but the items it did not take.
#pragma once

#include <memory>

namespace pcnmpc {

class HelperThread {
 public:
  HelperThread();  // starts the thread
  ~HelperThread();  // stops and joins it
  HelperThread(const HelperThread&) = delete;
  HelperThread& operator=(const HelperThread&) = delete;

  // fn(ctx, thread, item) for every item in [0, n), thread 0 the caller and 1 the helper; returns
  // when all are done, with the number of items the helper took. fn must not throw. Nothing is
  // allocated.
  int run(int n, void (*fn)(void*, int, int), void* ctx);

  // The same for a callable f(thread, item), without a copy of it.
  template <class F>
  int run(int n, F& f) {
    return run(n, [](void* c, int t, int i) { (*static_cast<F*>(c))(t, i); }, &f);
  }

 private:
  struct State;
  std::unique_ptr<State> s_;
};

}  // namespace pcnmpc
