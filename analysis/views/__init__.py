"""Recordings shown in rerun: the layout, the senders and sinks and a trial's view
(``trial``), the view that follows a recording as it is made (``live``), and the viewer's
own rendering of a view to an image (``render``)."""
